"""Predictions are valid masses whatever the weights; the shared projection by hand."""

from __future__ import annotations

import math

import pytest
import torch

from dpocc import evidential
from dpocc.models import residual_masses, valid_masses
from tests.models.names import MODELS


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


def test_residual_masses_by_hand():
    floor = 0.01
    base = torch.tensor([[0.95, 0.0, 0.0, 0.3], [0.0, 0.95, 0.0, 0.5]]).reshape(2, 1, 4)
    delta = torch.tensor([[0.0, 0.0, 2.0, -1.0], [0.0, 0.0, 0.0, 1.0]]).reshape(2, 1, 4)
    out = residual_masses(delta, base, floor)
    expected = []
    for j in range(4):
        o, f = base[0, 0, j].item(), base[1, 0, j].item()
        w = [
            (o + floor) * math.exp(delta[0, 0, j].item()),
            (f + floor) * math.exp(delta[1, 0, j].item()),
            1.0 - o - f + floor,
        ]
        expected.append([w[0] / sum(w), w[1] / sum(w)])
    torch.testing.assert_close(out, torch.tensor(expected).T.reshape(2, 1, 4))
    # a zero correction is the base pulled towards the vacuous mass by the floor
    torch.testing.assert_close(out[..., :2], (base[..., :2] + floor) / (1 + 3 * floor))


def test_residual_masses_have_gradient_everywhere():
    gen = torch.Generator().manual_seed(0)
    delta = (2 * torch.randn(8, 2, 6, 6, generator=gen)).requires_grad_()
    base = valid_masses(torch.rand(8, 2, 6, 6, generator=gen) * 1.5 - 0.25)
    out = residual_masses(delta, base)
    evidential.validate(out.detach(), atol=1e-6)
    # d m(A) / d delta_A = m(A) (1 - m(A)) > 0 in every cell, whatever the correction
    for a in (0, 1):
        (grad,) = torch.autograd.grad(out[:, a].sum(), delta, retain_graph=True)
        assert bool((grad[:, a] > 0).all())


def _scramble(model, scale, seed):
    """Random weights of a large scale, so raw outputs leave [0, 1] in every direction."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in model.parameters():
            p.copy_(scale * torch.randn(p.shape, generator=gen))


@pytest.mark.parametrize("name", MODELS)
@pytest.mark.parametrize("extrap_start", [None, 2])
@pytest.mark.parametrize("output", ["residual", "paper"])
def test_predictions_are_valid_for_random_weights_and_inputs(
    name, extrap_start, output, small_model, inputs
):
    model = small_model(name, output=output)
    seen_clipped = seen_interior = False
    for seed, scale in ((0, 0.3), (1, 1.0), (2, 3.0)):
        _scramble(model, scale, seed)
        masses, mask = inputs(t=4, seed=seed)
        with torch.no_grad():
            pred = model(masses, mask, extrap_start=extrap_start)
        for field in ("masses", "static", "dynamic"):
            value = getattr(pred, field)
            if value is not None:
                evidential.validate(value, name=f"{name}.{field}", atol=1e-6)
        if pred.conflict is not None:  # the renormalized fusion, as evaluated, is valid too
            normalized = evidential.renormalize(pred.masses, pred.conflict)
            evidential.validate(normalized, name=f"{name}.normalized", atol=1e-6)
        total = pred.masses.sum(dim=2)
        seen_clipped |= bool((total > 1 - 1e-6).any())
        seen_interior |= bool(((total > 0.01) & (total < 0.99)).any())
    if output == "paper":
        assert seen_interior and seen_clipped  # both regimes of the projection were exercised
    else:
        assert seen_interior
