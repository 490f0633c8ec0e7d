"""Causality of every model: output t never sees frames >= t; recursion never sees frames >= s."""

from __future__ import annotations

import pytest
import torch

from tests.models.names import MODELS

T = 5


def _perturbed(masses, mask, start):
    """Copies with every frame (and mask) from ``start`` on replaced by other valid values."""
    gen = torch.Generator().manual_seed(123)
    m2, k2 = masses.clone(), mask.clone()
    noise = torch.rand(m2[:, start:].shape, generator=gen, dtype=masses.dtype)
    m2[:, start:] = noise / noise.sum(dim=2, keepdim=True).clamp_min(1.0)
    k2[:, start:] = torch.rand(k2[:, start:].shape, generator=gen) < 0.5
    return m2, k2


@pytest.mark.parametrize("name", MODELS)
def test_teacher_forced_prediction_of_frame_t_ignores_frames_from_t(name, small_model, inputs):
    model = small_model(name)
    masses, mask = inputs(t=T)
    with torch.no_grad():
        base = model(masses, mask).masses
        for t in (1, 3):
            m2, k2 = _perturbed(masses, mask, t)
            out = model(m2, k2).masses
            # Outputs 0..t estimate frames 0..t from frames < t: unchanged, bit for bit.
            assert torch.equal(out[:, : t + 1], base[:, : t + 1]), f"{name}: t={t}"
            # The test can fail: output t+1 reads frame t, so it must move.
            assert not torch.allclose(out[:, t + 1], base[:, t + 1]), f"{name}: t={t} insensitive"


@pytest.mark.parametrize("name", MODELS)
@pytest.mark.parametrize("start", [0, 2])
def test_recursive_outputs_ignore_ground_truth_from_extrap_start(name, start, small_model, inputs):
    model = small_model(name)
    masses, mask = inputs(t=T)
    with torch.no_grad():
        base = model(masses, mask, extrap_start=start).masses
        m2, k2 = _perturbed(masses, mask, start)
        out = model(m2, k2, extrap_start=start).masses
        assert torch.equal(out, base), name
        if start > 0:
            # Sensitivity: the last ground-truth frame (start - 1) reaches every later output.
            m3, k3 = _perturbed(masses, mask, start - 1)
            out3 = model(m3, k3, extrap_start=start).masses
            for t in range(start, T):
                assert not torch.allclose(out3[:, t], base[:, t]), f"{name}: t={t}"
            # And the prefix up to extrap_start equals teacher forcing.
            forced = model(masses, mask).masses
            assert torch.equal(base[:, : start + 1], forced[:, : start + 1])


@pytest.mark.parametrize("name", MODELS)
def test_recursive_gradients_never_reach_frames_from_extrap_start(name, small_model, inputs):
    model = small_model(name)
    masses, mask = inputs(t=T)
    masses = masses.clone().requires_grad_(True)
    start = 2
    pred = model(masses, mask, extrap_start=start)
    (grad,) = torch.autograd.grad(pred.masses.sum(), masses)
    assert torch.count_nonzero(grad[:, start:]) == 0
    assert torch.count_nonzero(grad[:, start - 1]) > 0
