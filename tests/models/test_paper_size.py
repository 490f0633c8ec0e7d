"""The paper-size configs run forward and backward end to end (on a 32 x 32 grid)."""

from __future__ import annotations

from pathlib import Path

import hydra.utils
import pytest
import torch
from omegaconf import OmegaConf

from dpocc import evidential

CONF = Path(__file__).resolve().parents[2] / "dpocc" / "conf" / "model"


@pytest.mark.parametrize(
    "name",
    ["double_prong", "prednet", "predrnnpp", "predrnnpp_paper", "mim", "mim_paper", "simvp", "tau"],
)
def test_paper_config_trains_one_step_on_a_small_grid(name, inputs):
    cfg = OmegaConf.load(CONF / f"{name.removesuffix('_paper')}.yaml")
    if name.endswith("_paper"):
        cfg.variant = "paper"  # the printed equations
    if "height" in cfg:  # MIM's per-cell weights; SimVP's null grid follows the input
        cfg.height = cfg.width = 32
    torch.manual_seed(0)
    model = hydra.utils.instantiate(cfg)
    masses, mask = inputs(b=1, t=4, h=32, w=32)
    pred = model(masses, mask, extrap_start=2)
    evidential.validate(pred.masses, atol=1e-6)
    loss = (pred.masses[:, 1:] - masses[:, 1:]).abs().mean()
    loss.backward()
    grads = [p.grad for p in model.parameters()]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)
