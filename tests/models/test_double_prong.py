"""Double prong: parameter count, input split, Dempster fusion, gradients through the fusion."""

from __future__ import annotations

import pytest
import torch

from dpocc import evidential
from dpocc.models import DoubleProng


def _count(module):
    return sum(p.numel() for p in module.parameters())


def _prednet_params(stack, k=3):
    """PredNet parameter count from the layer structure, counted independently.

    The structure is that of docs/decisions.md, "PredNet semantics".
    """
    n, total = len(stack), 0
    for layer, s in enumerate(stack):
        c_in = 2 * s + s + (stack[layer + 1] if layer < n - 1 else 0)
        total += c_in * k * k * 4 * s + 4 * s  # gates
        total += s * k * k * s + s  # Ahat
        if layer < n - 1:
            total += 2 * s * k * k * stack[layer + 1] + stack[layer + 1]  # E_l -> A_{l+1}
    return total


def test_parameter_count_is_exactly_the_specs():
    model = DoubleProng()
    assert _count(model.static_prong) == 1_603_198 == _prednet_params((2, 48, 96))
    assert _count(model.dynamic_prong) == 275_518 == _prednet_params((2, 48))
    assert _count(model) == 1_878_716
    assert model.dynamic_prong.gates[1].dilation == (2, 2)
    assert model.downsampling == 4 and model.needs_mask and model.has_dynamic_output


def test_each_prong_sees_only_its_part(small_model, inputs):
    model = small_model("double_prong")
    masses, mask = inputs(t=4)
    m = mask.unsqueeze(2)
    with torch.no_grad():
        base = model(masses, mask)
        inside = model(torch.where(m, masses.flip(-1), masses), mask)  # change dynamic cells
        outside = model(torch.where(m, masses, masses.flip(-1)), mask)  # change static cells
    assert torch.equal(inside.static, base.static)
    assert not torch.allclose(inside.dynamic, base.dynamic)
    assert torch.equal(outside.dynamic, base.dynamic)
    assert not torch.allclose(outside.static, base.static)


def test_fusion_is_dempsters_rule_of_the_prong_outputs_unnormalized(small_model, inputs):
    model = small_model("double_prong")
    masses, mask = inputs(t=4)
    with torch.no_grad():
        pred = model(masses, mask)
    expected = evidential.combine(pred.static, pred.dynamic, normalize=False)
    torch.testing.assert_close(pred.masses, expected)
    torch.testing.assert_close(pred.conflict, evidential.conflict(pred.static, pred.dynamic))
    assert pred.conflict.shape == (2, 4, 16, 16) and pred.conflict.max() > 0
    # renormalizing by the returned conflict gives Dempster's rule with its normalization
    torch.testing.assert_close(
        evidential.renormalize(pred.masses, pred.conflict),
        evidential.combine(pred.static, pred.dynamic, normalize=True),
    )


def _make_vacuous(prong):
    """Output convolution -> relu(-1) = 0 everywhere: the prong predicts the vacuous mass."""
    with torch.no_grad():
        prong.ahat[0].weight.zero_()
        prong.ahat[0].bias.fill_(-1.0)


@pytest.mark.parametrize("normalize", [False, True])
@pytest.mark.parametrize("vacuous", ["dynamic", "static"])
def test_vacuous_prong_leaves_the_other_prongs_prediction(small_model, inputs, normalize, vacuous):
    model = small_model("double_prong", output="paper")
    _make_vacuous(getattr(model, f"{vacuous}_prong"))
    masses, mask = inputs(t=4)
    with torch.no_grad():
        pred = model(masses, mask)
    other = pred.static if vacuous == "dynamic" else pred.dynamic
    assert torch.count_nonzero(getattr(pred, vacuous)) == 0
    assert other.abs().max() > 0.05
    fused = evidential.renormalize(pred.masses, pred.conflict) if normalize else pred.masses
    # exact when unnormalized; Dempster's normalizer 1 - K = 1 may round by an ulp
    tol = {"atol": 1e-6, "rtol": 1e-6} if normalize else {"atol": 0.0, "rtol": 0.0}
    torch.testing.assert_close(fused, other, **tol)
    assert torch.count_nonzero(pred.conflict) == 0


def test_gradients_reach_both_prongs_through_the_fusion(small_model, inputs):
    model = small_model("double_prong")  # unnormalized fusion, as in training
    masses, mask = inputs(t=4)
    pred = model(masses, mask)
    loss = pred.masses[:, :, 0].sum()  # depends on the prongs only through the fusion
    g_static, g_dynamic = torch.autograd.grad(loss, [pred.static, pred.dynamic], retain_graph=True)
    s, d = pred.static.detach(), pred.dynamic.detach()
    # d/ds_O of s_O (1 - d_F) + (1 - s_O - s_F) d_O is 1 - d_F - d_O; d/ds_F is -d_O
    torch.testing.assert_close(g_static[:, :, 0], 1 - d[:, :, 1] - d[:, :, 0])
    torch.testing.assert_close(g_static[:, :, 1], -d[:, :, 0])
    torch.testing.assert_close(g_dynamic[:, :, 0], 1 - s[:, :, 1] - s[:, :, 0])
    loss.backward()
    for prong in (model.static_prong, model.dynamic_prong):
        for conv in (prong.ahat[0], prong.gates[0], prong.gates[-1], prong.target[0]):
            assert conv.weight.grad is not None and conv.weight.grad.abs().sum() > 0


def test_errors_list_static_then_dynamic_layers(small_model, inputs):
    model = small_model("double_prong")
    masses, mask = inputs(t=3)
    with torch.no_grad():
        pred = model(masses, mask)
    assert model.prong_layers == {"static": 3, "dynamic": 2}
    shapes = [tuple(e.shape) for e in pred.errors]
    assert shapes == [
        (2, 3, 4, 16, 16),
        (2, 3, 8, 8, 8),
        (2, 3, 12, 4, 4),
        (2, 3, 4, 16, 16),
        (2, 3, 8, 8, 8),
    ]


def test_mask_errors(small_model, inputs):
    model = small_model("double_prong")
    masses, mask = inputs(t=3)
    with pytest.raises(ValueError, match="needs the dynamic mask"):
        model(masses)
    with pytest.raises(ValueError, match="mask must have shape"):
        model(masses, mask[:, :2])
    with pytest.raises(ValueError, match=r"mask must be binary .* 0\.5"):
        model(masses, mask.float() * 0.5)


def test_a_network_config_with_the_former_normalize_key_loads_or_is_refused():
    from dpocc.forecaster import OccupancyForecaster

    config = {
        "_target_": "dpocc.models.DoubleProng",
        "static_stack_sizes": [2, 4, 8],
        "dynamic_stack_sizes": [2, 4],
    }
    args = {
        "sequence_length": 4,
        "extrap_start": None,
        "alpha": 10.0,
        "masked_weight": 0.0,
        "train_fusion_normalized": False,
        "eval_fusion_normalized": True,
    }
    old = OccupancyForecaster({**config, "normalize": False}, **args)
    assert "normalize" not in old.hparams["net"]  # what checkpoints made before it hold
    with pytest.raises(ValueError, match=r"loss\.train_fusion_normalized=true"):
        OccupancyForecaster({**config, "normalize": True}, **args)


@pytest.mark.parametrize("normalized", [False, True])
def test_the_module_trains_on_the_fusion_the_loss_setting_names(small_model, inputs, normalized):
    from dpocc.forecaster import OccupancyForecaster
    from dpocc.losses import forecast_loss

    net = small_model("double_prong")
    module = OccupancyForecaster(
        net,
        sequence_length=4,
        extrap_start=2,
        alpha=10.0,
        masked_weight=0.0,
        train_fusion_normalized=normalized,
        eval_fusion_normalized=True,
    )
    masses, mask = inputs(t=4)
    with torch.no_grad():
        loss, _ = module._loss({"masses": masses, "mask": mask})
        pred = net(masses, mask, extrap_start=2)
        fused = evidential.renormalize(pred.masses, pred.conflict) if normalized else pred.masses
        expected = forecast_loss(
            masses[:, 2:], mask[:, 2:], fused[:, 2:], pred.dynamic[:, 2:], alpha=10.0
        ).total
    torch.testing.assert_close(loss, expected)
    assert pred.conflict[:, 2:].max() > 0  # the two settings differ: the test can fail
