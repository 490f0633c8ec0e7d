"""The residual output head: an untrained network predicts persistence of its latest frame."""

from __future__ import annotations

import pytest
import torch

from dpocc import evidential
from dpocc.evidential import split_static_dynamic
from dpocc.models import DoubleProng, PredNet
from dpocc.models.base import RESIDUAL_FLOOR

from .conftest import _small

SINGLE = ("prednet", "predrnnpp", "mim")


def _persist(frame: torch.Tensor) -> torch.Tensor:
    """What the zero-initialized residual head makes of its base frame."""
    return (frame + RESIDUAL_FLOOR) / (1 + 3 * RESIDUAL_FLOOR)


@pytest.mark.parametrize("name", SINGLE)
@pytest.mark.parametrize("extrap_start", [None, 1, 3])
def test_untrained_network_repeats_its_latest_frame(name, extrap_start, inputs):
    torch.manual_seed(0)
    model = _small(name)
    masses, _ = inputs(t=5)
    with torch.no_grad():
        pred = model(masses, extrap_start=extrap_start).masses
    for t in range(1, 5):
        if extrap_start is None or t - 1 < extrap_start:
            latest = masses[:, t - 1]  # a true frame
        else:
            latest = pred[:, t - 1]  # the network's own estimate of frame t - 1
        torch.testing.assert_close(pred[:, t], _persist(latest), atol=1e-6, rtol=1e-5)


def test_untrained_double_prong_fuses_the_persistence_of_each_prong(inputs):
    torch.manual_seed(0)
    model = _small("double_prong")
    masses, mask = inputs(t=4)
    with torch.no_grad():
        pred = model(masses, mask)
    static, dynamic = split_static_dynamic(masses, mask)
    for t in range(1, 4):
        torch.testing.assert_close(pred.static[:, t], _persist(static[:, t - 1]), atol=1e-6, rtol=0)
        torch.testing.assert_close(
            pred.dynamic[:, t], _persist(dynamic[:, t - 1]), atol=1e-6, rtol=0
        )
        fused = evidential.combine(_persist(static[:, t - 1]), _persist(dynamic[:, t - 1]))
        normalized = evidential.renormalize(pred.masses[:, t], pred.conflict[:, t])
        torch.testing.assert_close(normalized, fused, atol=1e-6, rtol=1e-5)


def _heads(model):
    if isinstance(model, DoubleProng):
        return [model.static_prong.ahat[0], model.dynamic_prong.ahat[0]]
    return [model.ahat[0] if isinstance(model, PredNet) else model.readout]


def _raw_output_gradients(model, masses, mask):
    """Gradients of an L1 loss with respect to every raw output of the head convolutions."""
    raw = []

    def keep(_module, _args, out):
        out.retain_grad()
        raw.append(out)

    hooks = [h.register_forward_hook(keep) for h in _heads(model)]
    pred = model(masses, mask)
    for h in hooks:
        h.remove()
    (pred.masses[:, 1:] - torch.rand_like(pred.masses[:, 1:])).abs().sum().backward()
    if isinstance(model, PredNet | DoubleProng):  # PredNet's output 0 is not scored
        raw = [r for k, r in enumerate(raw) if k % masses.shape[1]]
    return [r.grad for r in raw]


@pytest.mark.parametrize("name", [*SINGLE, "double_prong"])
def test_every_raw_output_gets_a_gradient_at_initialization(name, inputs):
    """Unlike the paper's head (no gradient wherever a raw output leaves [0, 1]), the residual
    head passes a gradient to every raw output of every scored step."""
    masses, mask = inputs(t=4)
    torch.manual_seed(0)
    model = _small(name)
    grads = _raw_output_gradients(model, masses, mask)
    assert len(grads) == 3 * len(_heads(model))  # outputs 1..3 are scored
    assert all(bool((g != 0).all()) for g in grads)
    for head in _heads(model):
        assert not head.weight.any()  # starts at zero ...
        assert head.weight.grad.abs().sum() > 0  # ... and learns from the first step


@pytest.mark.parametrize("name", [*SINGLE, "double_prong"])
def test_unknown_output_head_is_refused(name):
    with pytest.raises(
        ValueError, match=r"output must be one of \['residual', 'paper'\], got 'relu'"
    ):
        _small(name, output="relu")


def test_the_dynamic_prong_can_have_its_own_head():
    from dpocc.models import DoubleProng

    net = DoubleProng(static_stack_sizes=[2, 4], dynamic_stack_sizes=[2, 4], dynamic_output="paper")
    assert net.static_prong.output == "residual" and net.dynamic_prong.output == "paper"
    assert DoubleProng(
        static_stack_sizes=[2, 4], dynamic_stack_sizes=[2, 4]
    ).dynamic_prong.output == ("residual")
