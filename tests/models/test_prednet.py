"""PredNet: Keras semantics, fused gates against four convolutions, dilation, layouts."""

from __future__ import annotations

import math

import pytest
import torch
from reference import GATES, SeparateGatePredNet

from dpocc.models import PredNet, hard_sigmoid


def test_hard_sigmoid_is_keras_not_torch():
    x = torch.tensor([-3.0, -2.5, -1.0, 0.0, 1.0, 2.5, 3.0])
    expected = torch.tensor([0.0, 0.0, 0.3, 0.5, 0.7, 1.0, 1.0])  # clip(0.2 x + 0.5, 0, 1)
    assert torch.allclose(hard_sigmoid(x), expected)
    assert not torch.allclose(hard_sigmoid(x), torch.nn.functional.hardsigmoid(x))


def _one_layer_by_hand():
    """A 1-layer PredNet with 1x1 kernels, zero gate weights and chosen biases."""
    model = PredNet(stack_sizes=(2,), kernel_size=1, channels_last=False, output="paper")
    with torch.no_grad():
        for p in model.parameters():
            p.zero_()
        # gate blocks [i, f, o, g], 2 channels each
        model.gates[0].bias.copy_(torch.tensor([0.5, 0.5, 1.0, 1.0, -1.0, -1.0, 0.5, 0.5]))
        model.ahat[0].weight[0, 0, 0, 0] = 2.0  # m(O) = relu(2 r_0 + 0.1)
        model.ahat[0].weight[1, 1, 0, 0] = 1.0  # m(F) = relu(r_1 + 0.7)
        model.ahat[0].bias.copy_(torch.tensor([0.1, 0.7]))
    return model


def test_one_layer_step_by_hand():
    model = _one_layer_by_hand()
    frames = torch.full((1, 3, 2, 4, 4), 0.25)
    pred = model(frames)
    i, f, o, g = 0.6, 0.7, 0.3, math.tanh(0.5)  # hard_sigmoid(0.5), (1.0), (-1.0); tanh(0.5)
    c0 = i * g
    c1 = f * c0 + i * g
    for t, c in ((0, c0), (1, c1)):
        r = o * math.tanh(c)
        m_o, m_f = min(2 * r + 0.1, 1.0), min(r + 0.7, 1.0)
        total = max(1.0, m_o + m_f)
        assert pred.masses[0, t, 0, 0, 0].item() == pytest.approx(m_o / total, abs=1e-6)
        assert pred.masses[0, t, 1, 0, 0].item() == pytest.approx(m_f / total, abs=1e-6)
    # error units of step t: [relu(Ahat - A), relu(A - Ahat)] against frame t
    e0 = pred.errors[0]
    assert e0.shape == (1, 3, 4, 4, 4)
    diff = pred.masses - frames
    assert torch.allclose(e0[:, :, :2], diff.clamp_min(0))
    assert torch.allclose(e0[:, :, 2:], (-diff).clamp_min(0))


def test_extrapolation_uses_previous_prediction_as_target(inputs):
    """Keras' extrap_start_time: from step s the previous frame prediction is the 'actual'."""
    torch.manual_seed(0)
    model = PredNet(stack_sizes=(2, 4, 6))
    with torch.no_grad():
        model.ahat[0].bias.fill_(0.3)
    masses, _ = inputs(t=5)
    for s in (0, 2):
        pred = model(masses, extrap_start=s)
        p, e0 = pred.masses, pred.errors[0]
        for t in range(5):
            if t < s:
                target = masses[:, t]
            else:
                target = p[:, t - 1] if t > 0 else torch.zeros_like(p[:, 0])
            assert torch.allclose(e0[:, t, :2], (p[:, t] - target).clamp_min(0), atol=1e-6)
            assert torch.allclose(e0[:, t, 2:], (target - p[:, t]).clamp_min(0), atol=1e-6)


@pytest.mark.parametrize(
    ("stack", "dilation"), [((2, 4, 6), 1), ((2, 4), (1, 2)), ((2, 3, 5, 4), (1, 2, 1, 2))]
)
@pytest.mark.parametrize("extrap_start", [None, 2])
def test_fused_gates_match_four_convolutions(stack, dilation, extrap_start, inputs):
    torch.manual_seed(0)
    fused = PredNet(stack_sizes=stack, dilation=dilation, output="paper")  # the reference's head
    with torch.no_grad():
        fused.ahat[0].bias.fill_(0.3)
    ref = SeparateGatePredNet.from_fused(fused)
    assert sum(p.numel() for p in ref.parameters()) == sum(p.numel() for p in fused.parameters())
    masses, _ = inputs(t=5)
    a = fused(masses, extrap_start=extrap_start)
    b = ref(masses, extrap_start=extrap_start)
    assert a.masses.abs().max() > 0.05
    torch.testing.assert_close(a.masses, b.masses, atol=1e-6, rtol=1e-5)
    for ea, eb in zip(a.errors, b.errors, strict=True):
        torch.testing.assert_close(ea, eb, atol=1e-6, rtol=1e-5)
    # Same gradients too: the fused weight's row blocks are the four gates' weights.
    a.masses.square().sum().backward()
    b.masses.square().sum().backward()
    for layer, conv in enumerate(fused.gates):
        k = fused.r_stack_sizes[layer]
        for j, gate in enumerate(GATES):
            torch.testing.assert_close(
                conv.weight.grad[j * k : (j + 1) * k],
                ref.gate_convs[gate][layer].weight.grad,
                atol=1e-5,
                rtol=1e-4,
            )
    torch.testing.assert_close(fused.target[0].weight.grad, ref.target[0].weight.grad)


def test_dilation_applies_to_the_layers_own_grid_convolutions():
    model = PredNet(stack_sizes=(2, 48), dilation=(1, 2))
    assert model.gates[1].dilation == (2, 2) and model.gates[1].padding == (2, 2)
    assert model.ahat[1].dilation == (2, 2)
    assert model.gates[0].dilation == (1, 1) and model.ahat[0].dilation == (1, 1)
    assert model.target[0].dilation == (1, 1)  # E_0 -> A_1 runs on layer 0's grid


def test_dilation_widens_the_receptive_field():
    """One step of layer 1: R_1(t) at a cell reads R_1(t-1) on a 3x3 stencil, spaced by d."""
    torch.manual_seed(0)
    for d, rows in ((1, [3, 4, 5]), (2, [2, 4, 6])):
        model = PredNet(stack_sizes=(2, 3), dilation=(1, d), channels_last=False)
        r1 = torch.randn(1, 3, 8, 8, requires_grad=True)
        fine, coarse = torch.zeros(1, 2, 16, 16), torch.zeros(1, 3, 8, 8)
        state = (fine, r1, fine, coarse, torch.zeros(1, 4, 16, 16), torch.zeros(1, 6, 8, 8))
        frame = torch.zeros(1, 2, 16, 16)
        out = model._step(frame, frame, *state)  # (frame, r0, r1, c0, c1, e0, e1)
        (g,) = torch.autograd.grad(out[2][0, :, 4, 4].sum(), r1)
        support = g.abs().sum(dim=(0, 1)) > 0
        assert torch.nonzero(support.any(dim=1)).flatten().tolist() == rows
        assert torch.nonzero(support.any(dim=0)).flatten().tolist() == rows


def test_channels_last_gives_the_same_function(inputs):
    torch.manual_seed(0)
    a = PredNet(stack_sizes=(2, 4, 6), channels_last=True).double()
    b = PredNet(stack_sizes=(2, 4, 6), channels_last=False).double()
    b.load_state_dict(a.state_dict())
    with torch.no_grad():
        a.ahat[0].bias.fill_(0.3)
        b.ahat[0].bias.fill_(0.3)
    masses, _ = inputs(t=4, dtype=torch.float64)
    torch.testing.assert_close(a(masses).masses, b(masses).masses)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"stack_sizes": (3, 8)}, "stack_sizes[0]"),
        ({"stack_sizes": (2, 8), "dilation": (1, 2, 2)}, "dilation"),
        ({"stack_sizes": (2, 8), "r_stack_sizes": (2,)}, "r_stack_sizes"),
        ({"stack_sizes": (2, 0)}, "stack_sizes"),
        ({"kernel_size": 4}, "kernel_size"),
    ],
)
def test_bad_config_names_the_field(kwargs, field):
    with pytest.raises((ValueError, TypeError), match=field.replace("[", r"\[")):
        PredNet(**kwargs)
