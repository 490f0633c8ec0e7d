"""Input checks, checkpointing, layouts and bf16 autocast: same function, clear errors."""

from __future__ import annotations

import pytest
import torch

from dpocc import evidential
from tests.models.names import MODELS


@pytest.mark.parametrize("name", MODELS)
def test_bad_inputs_name_the_argument(name, small_model, inputs):
    model = small_model(name)
    masses, mask = inputs(t=3)
    cases = [
        (masses[:, :, :1], "masses must have shape"),
        (masses[0], "masses must have shape"),
        (masses.to(torch.int64), "floating point"),
    ]
    for bad, message in cases:
        with pytest.raises((ValueError, TypeError), match=message):
            model(bad, mask)
    with pytest.raises(ValueError, match=r"extrap_start must lie in \[0, T = 3\], got 4"):
        model(masses, mask, extrap_start=4)
    with pytest.raises(TypeError, match="extrap_start"):
        model(masses, mask, extrap_start=1.0)


def test_grid_must_be_divisible_by_the_downsampling(small_model, inputs):
    model = small_model("double_prong")
    masses, mask = inputs(t=2, h=18, w=16)
    with pytest.raises(ValueError, match="divisible by downsampling = 4, got H = 18"):
        model(masses, mask)


@pytest.mark.parametrize("name", MODELS)
def test_checkpointing_computes_the_same_outputs_and_gradients(name, small_model, inputs):
    plain = small_model(name)
    ckpt = small_model(name, checkpoint=True)
    ckpt.load_state_dict(plain.state_dict())
    masses, mask = inputs(t=4)
    a = plain(masses, mask, extrap_start=2)
    b = ckpt(masses, mask, extrap_start=2)
    torch.testing.assert_close(a.masses, b.masses, atol=0, rtol=0)
    a.masses.square().sum().backward()
    b.masses.square().sum().backward()
    for (n, p), q in zip(plain.named_parameters(), ckpt.parameters(), strict=True):
        torch.testing.assert_close(p.grad, q.grad, msg=n)


@pytest.mark.parametrize(
    "name", ["predrnnpp", "predrnnpp_paper", "mim", "mim_paper", "double_prong", "simvp", "tau"]
)
def test_channels_last_is_the_same_function(name, small_model, inputs):
    a = small_model(name, channels_last=True).double()
    b = small_model(name, channels_last=False).double()
    b.load_state_dict(a.state_dict())
    masses, mask = inputs(t=4, dtype=torch.float64)
    torch.testing.assert_close(a(masses, mask).masses, b(masses, mask).masses)


@pytest.mark.parametrize("name", MODELS)
def test_bf16_autocast_runs_and_stays_close(name, small_model, inputs):
    model = small_model(name)
    masses, mask = inputs(t=4)
    reference = model(masses, mask).masses.detach()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        pred = model(masses, mask, extrap_start=2)
        forced = model(masses, mask)
    assert pred.masses.dtype == torch.float32  # outputs in the input's dtype
    evidential.validate(pred.masses, atol=1e-3)
    assert (forced.masses - reference).abs().max() < 0.05
    pred.masses.sum().backward()
    assert all(p.grad is not None for p in model.parameters() if p.requires_grad)
