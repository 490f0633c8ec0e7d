"""Predictions are valid masses whatever the weights; the shared projection by hand."""

from __future__ import annotations

import pytest
import torch

from dpocc import evidential
from dpocc.models import valid_masses

MODELS = ("prednet", "double_prong", "predrnnpp", "predrnnpp_paper", "mim", "mim_paper")


def test_valid_masses_by_hand():
    raw = torch.tensor([[1.5, -1.0, 0.4, 3.0], [0.5, 0.3, 0.4, 3.0]]).reshape(2, 1, 4)
    out = valid_masses(raw)
    # (1.5, 0.5) -> clip (1, 0.5) -> / 1.5; (-1, 0.3) -> (0, 0.3); (0.4, 0.4) unchanged;
    # (3, 3) -> (1, 1) -> (0.5, 0.5)
    expected = torch.tensor([[2 / 3, 0.0, 0.4, 0.5], [1 / 3, 0.3, 0.4, 0.5]]).reshape(2, 1, 4)
    torch.testing.assert_close(out, expected)


def test_valid_masses_of_anything_is_valid():
    gen = torch.Generator().manual_seed(0)
    raw = 10 * torch.randn(64, 2, 8, 8, generator=gen)
    evidential.validate(valid_masses(raw), atol=1e-6)


def _scramble(model, scale, seed):
    """Random weights of a large scale, so raw outputs leave [0, 1] in every direction."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in model.parameters():
            p.copy_(scale * torch.randn(p.shape, generator=gen))


@pytest.mark.parametrize("name", MODELS)
@pytest.mark.parametrize("extrap_start", [None, 2])
def test_predictions_are_valid_for_random_weights_and_inputs(
    name, extrap_start, small_model, inputs
):
    model = small_model(name)
    seen_clipped = seen_interior = False
    for seed, scale in ((0, 0.3), (1, 1.0), (2, 3.0)):
        _scramble(model, scale, seed)
        masses, mask = inputs(t=4, seed=seed)
        with torch.no_grad():
            kwargs = {"normalize": True} if name == "double_prong" and seed == 1 else {}
            pred = model(masses, mask, extrap_start=extrap_start, **kwargs)
        for field in ("masses", "static", "dynamic"):
            value = getattr(pred, field)
            if value is not None:
                evidential.validate(value, name=f"{name}.{field}", atol=1e-6)
        total = pred.masses.sum(dim=2)
        seen_clipped |= bool((total > 1 - 1e-6).any())
        seen_interior |= bool(((total > 0.01) & (total < 0.99)).any())
    assert seen_interior and seen_clipped  # both regimes of the projection were exercised
