"""The ``size`` group: paper (default), demo and tiny widths of every network (issue 13)."""

from __future__ import annotations

from pathlib import Path

import hydra.utils
import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

REPO = Path(__file__).resolve().parents[1]
CONF = REPO / "dpocc" / "conf"
MODELS = sorted(p.stem for p in (CONF / "model").glob("*.yaml"))
SIZES = sorted(p.stem for p in (CONF / "size").glob("*.yaml"))


def _model(overrides: list[str]) -> dict:
    with initialize_config_dir(str(CONF), version_base="1.3"):
        return OmegaConf.to_container(compose("train", overrides=overrides).model)


def _count(model_cfg: dict, grid: int = 32) -> int:
    cfg = dict(model_cfg)
    for key in ("height", "width"):  # MIM's per-cell weights: null follows the data grid
        if key in cfg and cfg[key] is None:
            cfg[key] = grid
    return sum(p.numel() for p in hydra.utils.instantiate(cfg).parameters())


def test_every_size_has_every_network():
    assert SIZES == ["demo", "paper", "tiny"]
    for size in SIZES:
        assert sorted(p.stem for p in (CONF / "model_size" / size).glob("*.yaml")) == MODELS


@pytest.mark.parametrize("model", MODELS)
def test_default_size_is_the_paper_config_unchanged(model):
    own = OmegaConf.to_container(OmegaConf.load(CONF / "model" / f"{model}.yaml"))
    assert _model([f"model={model}"]) == own
    assert _model([f"model={model}", "size=paper"]) == own
    # the command line still lands on top of the size
    assert _model([f"model={model}", "size=demo", "model.checkpoint=true"])["checkpoint"] is True


# The networks `make demo` trained (experiments/demo/README.md, 0.21M / 0.14M / 0.04M / 0.12M),
# set through dpocc/conf/pipeline/demo.yaml's model_overrides before the size group existed.
DEMO_OVERRIDES = {
    "double_prong": ["model.static_stack_sizes=[2,16,32]", "model.dynamic_stack_sizes=[2,16]"],
    "mim": [
        "model.hidden_channels=8",
        "model.height=null",
        "model.width=null",
        "model.checkpoint=false",
    ],
    "predrnnpp": ["model.hidden_channels=8", "model.kernel_size=3", "model.checkpoint=false"],
    "prednet": ["model.stack_sizes=[2,16,24]"],
    # 8 encoder, 32 translator channels (in the demo since 2026-12-18)
    "simvp": ["model.hid_S=8", "model.hid_T=32"],
    "tau": ["model.hid_S=8", "model.hid_T=32"],
}
DEMO_COUNTS = {
    "double_prong": 212_156,
    "mim": 135_546,
    "predrnnpp": 38_282,
    "prednet": 120_526,
    "simvp": 127_762,
    "tau": 125_290,
}


@pytest.mark.parametrize("model", MODELS)
def test_demo_size_is_the_demos_networks(model):
    demo = _model(["experiment=demo", f"model={model}", "size=demo"])
    assert demo == _model(["experiment=demo", f"model={model}", *DEMO_OVERRIDES[model]])
    assert _count(demo) == DEMO_COUNTS[model]
    preset = OmegaConf.load(CONF / "pipeline" / "demo.yaml")
    assert "size=demo" in preset.train
    assert not any(o.startswith("model.") for o in preset.model_overrides.get(model, []))


@pytest.mark.parametrize("model", MODELS)
def test_sizes_shrink_every_network_and_keep_its_layers(model):
    counts = {s: _count(_model([f"model={model}", f"size={s}"])) for s in SIZES}
    assert counts["tiny"] < counts["demo"] < counts["paper"], counts
    paper, tiny = (_model([f"model={model}", f"size={s}"]) for s in ("paper", "tiny"))
    assert tiny["_target_"] == paper["_target_"]
    for key in ("stack_sizes", "static_stack_sizes", "dynamic_stack_sizes"):
        if key in paper:  # depth is not a width: the same number of layers
            assert len(tiny[key]) == len(paper[key])
    assert tiny.get("n_layers") == paper.get("n_layers")
    for key in ("N_S", "N_T"):  # SimVP's and TAU's depths
        assert tiny.get(key) == paper.get(key)
    # a command-line width still wins over the size
    if "hidden_channels" in paper:
        assert (
            _model([f"model={model}", "size=tiny", "model.hidden_channels=6"])["hidden_channels"]
            == 6
        )


def test_unknown_size_lists_the_choices():
    with pytest.raises(Exception, match="size/huge") as err:
        _model(["size=huge"])
    assert "tiny" in str(err.value) and "demo" in str(err.value)


@pytest.mark.parametrize(("model", "count"), [("predrnnpp", 41_002), ("mim", 139_786)])
def test_demo_size_of_the_printed_equations(model, count):
    """docs/models.md's counts of ``size=demo`` with ``model.variant=paper``."""
    assert _count(_model([f"model={model}", "size=demo", "model.variant=paper"])) == count
