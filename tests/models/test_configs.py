"""Paper-size parameter counts and the Hydra configs that build them (no forward passes)."""

from __future__ import annotations

from pathlib import Path

import hydra.utils
import pytest
from omegaconf import OmegaConf

from dpocc.models import MIM, DoubleProng, Forecaster, PredNet, PredRNNpp

CONF = Path(__file__).resolve().parents[2] / "dpocc" / "conf" / "model"

# paper, Table I: parameters x 1e6
PAPER = {"double_prong": 1.8, "prednet": 1.2, "predrnnpp": 1.8, "mim": 6.8}
EXACT = {"double_prong": 1_878_716, "prednet": 1_232_158, "predrnnpp": 1_632_546, "mim": 6_873_570}
# The configs' option variant=paper (the printed equations of PredRNN++ and MIM).
EXACT_PAPER = {"predrnnpp": 1_778_594, "mim": 6_938_914}
# Within 5% of the paper's table, but the released PredRNN++ (1x1 W_1x1): 9.3% under its 1.8M.
TOLERANCE = {"predrnnpp": 0.10}
CLASSES = {"double_prong": DoubleProng, "prednet": PredNet, "predrnnpp": PredRNNpp, "mim": MIM}


def _count(model):
    return sum(p.numel() for p in model.parameters())


@pytest.mark.parametrize("name", sorted(PAPER))
def test_config_instantiates_the_paper_size_model(name):
    cfg = OmegaConf.load(CONF / f"{name}.yaml")
    model = hydra.utils.instantiate(cfg)
    assert isinstance(model, CLASSES[name]) and isinstance(model, Forecaster)
    n = _count(model)
    assert n == EXACT[name]
    assert abs(n - PAPER[name] * 1e6) <= TOLERANCE.get(name, 0.05) * PAPER[name] * 1e6
    if name in EXACT_PAPER:
        cfg.variant = "paper"
        n = _count(hydra.utils.instantiate(cfg))
        assert n == EXACT_PAPER[name]
        assert abs(n - PAPER[name] * 1e6) <= 0.05 * PAPER[name] * 1e6


def test_counts_follow_from_the_layer_formulas():
    """Independent counts from the printed equations in each module's docstring (the released
    ones: test_variants.py)."""
    nh, k = 32, 5
    causal = lambda c_in: (  # noqa: E731
        2 * ((c_in + 2 * nh) * k * k * 3 * nh + 3 * nh)  # W1, W2
        + (nh * k * k * nh + nh)  # W3
        + ((c_in + 2 * nh) * k * k * nh + nh)  # W4
        + (2 * nh * k * k * nh + nh)  # W5
    )
    ghu = 2 * nh * k * k * 2 * nh + 2 * nh
    assert _count(PredRNNpp(variant="paper")) == causal(2) + 2 * causal(nh) + ghu + (nh * 2 + 2)

    k, hw = 3, 128 * 128
    st_lstm = (
        (2 + nh) * k * k * 4 * nh + 4 * nh
        + (2 + nh) * k * k * 3 * nh + 3 * nh
        + 2 * nh * k * k * nh + nh
        + 2 * nh * nh + nh
    )  # fmt: skip
    module = 2 * nh * k * k * 4 * nh + 4 * nh + 3 * nh * hw
    block = (
        2 * (2 * nh * k * k * 3 * nh + 3 * nh)
        + 2 * module
        + 2 * nh * k * k * nh + nh
        + 2 * nh * nh + nh
    )  # fmt: skip
    assert _count(MIM(variant="paper")) == st_lstm + 2 * block + (nh * 2 + 2)
    for variant in ("paper", "released"):  # the per-pixel peepholes dominate
        assert 12 * nh * hw / _count(MIM(variant=variant)) > 0.9


def test_prednet_alternative_size_of_the_spec():
    assert _count(PredNet((2, 64, 64))) == 1_187_806  # the other size near 1.2M
    assert _count(PredNet((2, 48, 96))) == 1_603_198


def test_downsampling_and_flags():
    assert PredNet().downsampling == 4 and not PredNet().needs_mask
    assert PredRNNpp(hidden_channels=2).downsampling == 1
    assert not PredRNNpp(hidden_channels=2).has_dynamic_output
