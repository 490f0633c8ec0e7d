"""One home for every value of ``dpocc.generate`` (issue 12): the structured configs of
:mod:`dpocc.schema` hold each default once, the YAML files only what differs from them, and a
misspelt override fails with the name of the key."""

from __future__ import annotations

import dataclasses
import inspect
import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException
from omegaconf import OmegaConf

from dpocc.eogm.config import EogmConfig
from dpocc.generate import DEFAULT_DATASET
from dpocc.schema import DatasetConfig, GenerateConfig, WaymoConfig, structured
from dpocc.sources.sim import SimSource
from dpocc.sources.sim.config import SimConfig
from dpocc.sources.waymo import WaymoSource

REPO = Path(__file__).resolve().parents[1]
CONF = REPO / "dpocc" / "conf"

# The YAML files that a schema types, and the schema: each value they set must differ from the
# schema's default, or it is written twice.
TYPED = {
    "generate.yaml": GenerateConfig,
    "source/sim.yaml": SimConfig,
    "source/waymo.yaml": WaymoConfig,
    **{f"eogm/{p.name}": EogmConfig for p in sorted((CONF / "eogm").glob("*.yaml"))},
}


def _python(cwd: Path, *args: str) -> subprocess.CompletedProcess:
    """``python *args`` in ``cwd`` (not the checkout), with the checkout on the path."""
    path = os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])
    env = {**os.environ, "PYTHONPATH": path, "PYTHONWARNINGS": "ignore"}
    return subprocess.run(
        [sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=300
    )


def _compose(*overrides: str):
    with initialize_config_dir(str(CONF), version_base="1.3"):
        return compose("generate", overrides=list(overrides))


def _leaves(node: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(node, dict):
        out = {}
        for key, value in node.items():
            out.update(_leaves(value, f"{prefix}{key}."))
        return out
    return {prefix[:-1]: node}


def _schema_classes(cls: type, seen: set[type] | None = None) -> set[type]:
    """``cls`` and the dataclasses of its fields, recursively."""
    seen = set() if seen is None else seen
    seen.add(cls)
    for f in dataclasses.fields(cls):
        if f.default_factory is not dataclasses.MISSING and dataclasses.is_dataclass(
            f.default_factory
        ):
            _schema_classes(f.default_factory, seen)
    return seen


# ------------------------------------------------------------------------ a typo names the key
TYPOS = [
    ("source.lidr.columns=1", "Key 'lidr' not in 'SimConfig'"),
    ("source.lidar.colums=1024", "Key 'colums' not in 'LidarConfig'"),
    ("source.agents.vehicle.max_sped=3", "Key 'max_sped' not in 'VehicleConfig'"),
    ("eogm.alpah=0.5", "Key 'alpah' not in 'EogmConfig'"),
    ("eogm.ground.max_stp=0.3", "Key 'max_stp' not in 'GroundConfig'"),
    ("workrs=2", "Key 'workrs' not in 'GenerateConfig'"),
    ("dataset.val.strid=10", "Key 'strid' not in 'ValWindows'"),
    ("dataset.split.fractions={train:0.5,vall:0.5}", "Key 'vall' not in 'SplitFractions'"),
    ("workers=two", "full_key: workers"),
    ("source.lidar.columns=many", "full_key: source.lidar.columns"),
    ("eogm.alpha=high", "full_key: eogm.alpha"),
    ("merge=maybe", "full_key: merge"),
]


@pytest.mark.parametrize(("override", "message"), TYPOS, ids=[t[0] for t in TYPOS])
def test_a_misspelt_or_mistyped_override_names_the_key(override, message):
    with pytest.raises(ConfigCompositionException) as info:
        _compose(override)
    assert message in f"{info.value} {info.value.__cause__}"


@pytest.mark.parametrize(
    ("override", "message"),
    [
        (
            "source.lidr.columns=1",
            "source.lidr.columns: no such setting (did you mean source.lidar.columns?)",
        ),
        (
            "eogm.ground.flatnes=0.1",
            "eogm.ground.flatnes: no such setting (did you mean eogm.ground.flatness?)",
        ),
        (
            "dataset.tset.stride=5",
            "dataset.tset.stride: no such setting (did you mean dataset.test.stride?)",
        ),
    ],
)
def test_the_command_refuses_a_misspelt_override(tmp_path, override, message):
    """``python -m dpocc.generate`` with a typo in source.*, eogm.* or its own keys: exit 1 with
    one line naming the key and the closest one, before anything is written."""
    res = _python(tmp_path, "-m", "dpocc.generate", override, f"out_dir={tmp_path / 'out'}")
    assert res.returncode == 1, res.stderr[-2000:]
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"dpocc.generate: error: {message}")
    assert not (tmp_path / "out").exists()


def test_overrides_in_use_still_compose():
    """The overrides of the Makefile, README, docs and pipeline presets."""
    cfg = _compose(
        "grid=cpu",
        "source.num_segments=60",
        "source.frames_per_segment=100",
        "source.lidar.columns=1024",
        "workers=2",
        "dataset.split.fractions={train:0.35,val:0.1,test:0.55}",
        "dataset.val.stride=10",
        "shard=1/4",
        "merge=true",
        "eogm.interpolation=nearest",
        "eogm.ground.max_step=null",
        "eogm.moving_thresholds.sign=0.5",
    )
    assert cfg.source.num_segments == 60 and cfg.source.lidar.columns == 1024
    assert cfg.dataset.split.fractions.test == 0.55 and cfg.dataset.val.stride == 10
    assert cfg.shard == "1/4" and cfg.merge is True and cfg.workers == 2
    assert cfg.eogm.ground.max_step is None and cfg.eogm.moving_thresholds.sign == 0.5
    waymo = _compose("source=waymo", "source.root=/data/wod", "source.split=validation")
    assert waymo.source.root == "/data/wod" and waymo.source.split == "validation"
    assert OmegaConf.get_type(waymo.source) is WaymoConfig and waymo.source.return_index == 1


# ------------------------------------------------------------------------ no value twice
@pytest.mark.parametrize("name", sorted(TYPED))
def test_no_yaml_value_repeats_its_schema(name):
    """A typed YAML file sets only what differs from the dataclass defaults."""
    raw = OmegaConf.to_container(OmegaConf.load(CONF / name))
    raw.pop("hydra", None)
    defaults = raw.pop("defaults", [])
    if not name.startswith("eogm/"):  # the eogm group is typed by GenerateConfig.eogm
        assert any(isinstance(d, str) and d.startswith("/schema/") for d in defaults), defaults
    schema = OmegaConf.structured(TYPED[name])
    for key, value in _leaves(raw).items():
        assert OmegaConf.select(schema, key, default="<absent>") != "<absent>", key
        assert OmegaConf.select(schema, key) != value, (
            f"{name}: {key}: {value!r} repeats the default"
        )


def test_the_composed_config_is_the_schemas_and_the_presets():
    cfg = _compose()
    for node, cls in (("source", SimConfig), ("dataset", DatasetConfig)):
        assert OmegaConf.get_type(cfg[node]) is cls
        assert OmegaConf.to_container(cfg[node]) == OmegaConf.to_container(
            OmegaConf.structured(cls)
        )
    paper = OmegaConf.merge(structured(EogmConfig), OmegaConf.load(CONF / "eogm/paper.yaml"))
    assert OmegaConf.to_container(cfg.eogm) == OmegaConf.to_container(paper)


def test_the_python_defaults_are_the_schemas():
    assert DEFAULT_DATASET == dataclasses.asdict(DatasetConfig())
    params = inspect.signature(SimSource).parameters
    for name in ("num_segments", "seed", "frames_per_segment"):
        assert params[name].default == getattr(SimConfig(), name), name
    params = inspect.signature(WaymoSource).parameters
    for name in ("split", "segments", "return_index"):
        assert params[name].default == getattr(WaymoConfig, name), name


@pytest.mark.parametrize(
    "cls",
    sorted(
        _schema_classes(GenerateConfig) | _schema_classes(SimConfig) | {WaymoConfig},
        key=lambda c: c.__name__,
    ),
    ids=lambda c: c.__name__,
)
def test_every_setting_is_documented(cls):
    """Each field is named in its class's ``Attributes:`` (the YAML comments moved there)."""
    doc = inspect.cleandoc(cls.__doc__ or "")
    assert "Attributes:" in doc, cls
    named: set[str] = set()
    pending = ""
    for line in doc.split("Attributes:", 1)[1].splitlines():
        if not (pending or re.match(r"^ {4}\S", line)):
            continue  # a continuation of an attribute's text
        text = pending + line.strip()
        if text.endswith(" /"):  # "a / b /" goes on: names on the next line
            pending = text + " "
            continue
        pending = ""
        named.update(n.strip() for n in text.split(":", 1)[0].split("/"))
    missing = [f.name for f in dataclasses.fields(cls) if f.name not in named]
    assert not missing, f"{cls.__name__}: undocumented {missing}"


# ------------------------------------------------------------------------ found from anywhere
def test_the_schemas_are_found_without_dpocc_imported_and_load_no_torch(tmp_path):
    """Hydra's plugin discovery registers them (``hydra_plugins/dpocc_schemas``): a fresh
    process that composes from the folder finds them, and composing loads no torch (``--help``
    and Tab completion stay fast)."""
    code = (
        "import sys\n"
        "from hydra import compose, initialize_config_dir\n"
        "from omegaconf import OmegaConf\n"
        f"with initialize_config_dir({str(CONF)!r}, version_base='1.3'):\n"
        "    cfg = compose('generate', overrides=['source.lidar.columns=1024'])\n"
        "print(OmegaConf.get_type(cfg.source).__name__, cfg.source.lidar.columns)\n"
        "print('torch' in sys.modules)\n"
    )
    res = _python(tmp_path, "-c", code)
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.split() == ["SimConfig", "1024", "False"]
