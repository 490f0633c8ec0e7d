"""SimVP (gSTA) and TAU: OpenSTL's parameter names, its function, the rollout, the sizes.

OpenSTL itself is not installed here. Its state-dict keys below were written from a reading of
``openstl/models/simvp_model.py`` and ``openstl/modules/simvp_modules.py`` (not from dpocc), for
``SimVP_Model(in_shape=(2, 2, 8, 8), hid_S=4, hid_T=16, N_S=2, N_T=3, mlp_ratio=2)``; the
function is checked against a re-implementation from the same reading in plain
``torch.nn.functional`` calls, and on a case small enough to compute by hand.
"""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from dpocc.models import TAU, SimVP
from dpocc.models.base import RESIDUAL_FLOOR
from dpocc.models.simvp import SimVPCore

# ``SimVP_Model(...).state_dict()`` of OpenSTL, model_type="gSTA": key -> shape.
OPENSTL_GSTA = {
    "enc.enc.0.conv.conv.weight": (4, 2, 3, 3),
    "enc.enc.0.conv.conv.bias": (4,),
    "enc.enc.0.conv.norm.weight": (4,),
    "enc.enc.0.conv.norm.bias": (4,),
    "enc.enc.1.conv.conv.weight": (4, 4, 3, 3),
    "enc.enc.1.conv.conv.bias": (4,),
    "enc.enc.1.conv.norm.weight": (4,),
    "enc.enc.1.conv.norm.bias": (4,),
    "dec.dec.0.conv.conv.0.weight": (16, 4, 3, 3),
    "dec.dec.0.conv.conv.0.bias": (16,),
    "dec.dec.0.conv.norm.weight": (4,),
    "dec.dec.0.conv.norm.bias": (4,),
    "dec.dec.1.conv.conv.weight": (4, 4, 3, 3),
    "dec.dec.1.conv.conv.bias": (4,),
    "dec.dec.1.conv.norm.weight": (4,),
    "dec.dec.1.conv.norm.bias": (4,),
    "dec.readout.weight": (2, 4, 1, 1),
    "dec.readout.bias": (2,),
    "hid.enc.0.block.layer_scale_1": (8,),
    "hid.enc.0.block.layer_scale_2": (8,),
    "hid.enc.0.block.norm1.weight": (8,),
    "hid.enc.0.block.norm1.bias": (8,),
    "hid.enc.0.block.norm1.running_mean": (8,),
    "hid.enc.0.block.norm1.running_var": (8,),
    "hid.enc.0.block.norm1.num_batches_tracked": (),
    "hid.enc.0.block.attn.proj_1.weight": (8, 8, 1, 1),
    "hid.enc.0.block.attn.proj_1.bias": (8,),
    "hid.enc.0.block.attn.spatial_gating_unit.conv0.weight": (8, 1, 5, 5),
    "hid.enc.0.block.attn.spatial_gating_unit.conv0.bias": (8,),
    "hid.enc.0.block.attn.spatial_gating_unit.conv_spatial.weight": (8, 1, 7, 7),
    "hid.enc.0.block.attn.spatial_gating_unit.conv_spatial.bias": (8,),
    "hid.enc.0.block.attn.spatial_gating_unit.conv1.weight": (16, 8, 1, 1),
    "hid.enc.0.block.attn.spatial_gating_unit.conv1.bias": (16,),
    "hid.enc.0.block.attn.proj_2.weight": (8, 8, 1, 1),
    "hid.enc.0.block.attn.proj_2.bias": (8,),
    "hid.enc.0.block.norm2.weight": (8,),
    "hid.enc.0.block.norm2.bias": (8,),
    "hid.enc.0.block.norm2.running_mean": (8,),
    "hid.enc.0.block.norm2.running_var": (8,),
    "hid.enc.0.block.norm2.num_batches_tracked": (),
    "hid.enc.0.block.mlp.fc1.weight": (16, 8, 1, 1),
    "hid.enc.0.block.mlp.fc1.bias": (16,),
    "hid.enc.0.block.mlp.dwconv.dwconv.weight": (16, 1, 3, 3),
    "hid.enc.0.block.mlp.dwconv.dwconv.bias": (16,),
    "hid.enc.0.block.mlp.fc2.weight": (8, 16, 1, 1),
    "hid.enc.0.block.mlp.fc2.bias": (8,),
    "hid.enc.0.reduction.weight": (16, 8, 1, 1),
    "hid.enc.0.reduction.bias": (16,),
    "hid.enc.1.block.layer_scale_1": (16,),
    "hid.enc.1.block.layer_scale_2": (16,),
    "hid.enc.1.block.norm1.weight": (16,),
    "hid.enc.1.block.norm1.bias": (16,),
    "hid.enc.1.block.norm1.running_mean": (16,),
    "hid.enc.1.block.norm1.running_var": (16,),
    "hid.enc.1.block.norm1.num_batches_tracked": (),
    "hid.enc.1.block.attn.proj_1.weight": (16, 16, 1, 1),
    "hid.enc.1.block.attn.proj_1.bias": (16,),
    "hid.enc.1.block.attn.spatial_gating_unit.conv0.weight": (16, 1, 5, 5),
    "hid.enc.1.block.attn.spatial_gating_unit.conv0.bias": (16,),
    "hid.enc.1.block.attn.spatial_gating_unit.conv_spatial.weight": (16, 1, 7, 7),
    "hid.enc.1.block.attn.spatial_gating_unit.conv_spatial.bias": (16,),
    "hid.enc.1.block.attn.spatial_gating_unit.conv1.weight": (32, 16, 1, 1),
    "hid.enc.1.block.attn.spatial_gating_unit.conv1.bias": (32,),
    "hid.enc.1.block.attn.proj_2.weight": (16, 16, 1, 1),
    "hid.enc.1.block.attn.proj_2.bias": (16,),
    "hid.enc.1.block.norm2.weight": (16,),
    "hid.enc.1.block.norm2.bias": (16,),
    "hid.enc.1.block.norm2.running_mean": (16,),
    "hid.enc.1.block.norm2.running_var": (16,),
    "hid.enc.1.block.norm2.num_batches_tracked": (),
    "hid.enc.1.block.mlp.fc1.weight": (32, 16, 1, 1),
    "hid.enc.1.block.mlp.fc1.bias": (32,),
    "hid.enc.1.block.mlp.dwconv.dwconv.weight": (32, 1, 3, 3),
    "hid.enc.1.block.mlp.dwconv.dwconv.bias": (32,),
    "hid.enc.1.block.mlp.fc2.weight": (16, 32, 1, 1),
    "hid.enc.1.block.mlp.fc2.bias": (16,),
    "hid.enc.2.block.layer_scale_1": (16,),
    "hid.enc.2.block.layer_scale_2": (16,),
    "hid.enc.2.block.norm1.weight": (16,),
    "hid.enc.2.block.norm1.bias": (16,),
    "hid.enc.2.block.norm1.running_mean": (16,),
    "hid.enc.2.block.norm1.running_var": (16,),
    "hid.enc.2.block.norm1.num_batches_tracked": (),
    "hid.enc.2.block.attn.proj_1.weight": (16, 16, 1, 1),
    "hid.enc.2.block.attn.proj_1.bias": (16,),
    "hid.enc.2.block.attn.spatial_gating_unit.conv0.weight": (16, 1, 5, 5),
    "hid.enc.2.block.attn.spatial_gating_unit.conv0.bias": (16,),
    "hid.enc.2.block.attn.spatial_gating_unit.conv_spatial.weight": (16, 1, 7, 7),
    "hid.enc.2.block.attn.spatial_gating_unit.conv_spatial.bias": (16,),
    "hid.enc.2.block.attn.spatial_gating_unit.conv1.weight": (32, 16, 1, 1),
    "hid.enc.2.block.attn.spatial_gating_unit.conv1.bias": (32,),
    "hid.enc.2.block.attn.proj_2.weight": (16, 16, 1, 1),
    "hid.enc.2.block.attn.proj_2.bias": (16,),
    "hid.enc.2.block.norm2.weight": (16,),
    "hid.enc.2.block.norm2.bias": (16,),
    "hid.enc.2.block.norm2.running_mean": (16,),
    "hid.enc.2.block.norm2.running_var": (16,),
    "hid.enc.2.block.norm2.num_batches_tracked": (),
    "hid.enc.2.block.mlp.fc1.weight": (32, 16, 1, 1),
    "hid.enc.2.block.mlp.fc1.bias": (32,),
    "hid.enc.2.block.mlp.dwconv.dwconv.weight": (32, 1, 3, 3),
    "hid.enc.2.block.mlp.dwconv.dwconv.bias": (32,),
    "hid.enc.2.block.mlp.fc2.weight": (16, 32, 1, 1),
    "hid.enc.2.block.mlp.fc2.bias": (16,),
    "hid.enc.2.reduction.weight": (8, 16, 1, 1),
    "hid.enc.2.reduction.bias": (8,),
}
# model_type="tau": the gate's 1 x 1 convolution keeps d channels and the squeeze-and-excitation
# adds two bias-free linear layers, d -> d // max(d // 16, 4) -> d (blocks of 8, 16, 16 channels).
OPENSTL_TAU_CHANGES = {
    "hid.enc.0.block.attn.spatial_gating_unit.conv1.weight": (8, 8, 1, 1),
    "hid.enc.0.block.attn.spatial_gating_unit.conv1.bias": (8,),
    "hid.enc.0.block.attn.spatial_gating_unit.fc.0.weight": (2, 8),
    "hid.enc.0.block.attn.spatial_gating_unit.fc.2.weight": (8, 2),
    "hid.enc.1.block.attn.spatial_gating_unit.conv1.weight": (16, 16, 1, 1),
    "hid.enc.1.block.attn.spatial_gating_unit.conv1.bias": (16,),
    "hid.enc.1.block.attn.spatial_gating_unit.fc.0.weight": (4, 16),
    "hid.enc.1.block.attn.spatial_gating_unit.fc.2.weight": (16, 4),
    "hid.enc.2.block.attn.spatial_gating_unit.conv1.weight": (16, 16, 1, 1),
    "hid.enc.2.block.attn.spatial_gating_unit.conv1.bias": (16,),
    "hid.enc.2.block.attn.spatial_gating_unit.fc.0.weight": (4, 16),
    "hid.enc.2.block.attn.spatial_gating_unit.fc.2.weight": (16, 4),
}
OPENSTL_TAU = {**OPENSTL_GSTA, **OPENSTL_TAU_CHANGES}
SMALL = {"hid_S": 4, "hid_T": 16, "N_S": 2, "N_T": 3, "mlp_ratio": 2.0}


def _expected(model_type: str) -> dict[str, tuple[int, ...]]:
    return OPENSTL_GSTA if model_type == "gSTA" else OPENSTL_TAU


def _openstl_state_dict(model_type: str, seed: int = 0) -> dict[str, torch.Tensor]:
    """A state dict under OpenSTL's names with random float64 values (positive variances)."""
    gen = torch.Generator().manual_seed(seed)
    sd = {}
    for key, shape in _expected(model_type).items():
        if key.endswith("num_batches_tracked"):
            sd[key] = torch.tensor(7)
        elif key.endswith("running_var"):
            sd[key] = 0.5 + torch.rand(shape, generator=gen, dtype=torch.float64)
        else:
            sd[key] = 0.5 * torch.randn(shape, generator=gen, dtype=torch.float64)
    return sd


# A re-implementation of OpenSTL's SimVP_Model from the same reading, in functional calls only.


def _reference(sd, x, model_type, n_s, n_t, training, k_enc=3, k_dec=3):
    def conv(name, v, **kw):
        return F.conv2d(v, sd[f"{name}.weight"], sd[f"{name}.bias"], **kw)

    def convsc(name, v, k, down=False, up=False):
        stride = 2 if down else 1
        pad = (k - stride + 1) // 2
        if up:
            y = F.pixel_shuffle(conv(f"{name}.conv.conv.0", v, padding=pad), 2)
        else:
            y = conv(f"{name}.conv.conv", v, stride=stride, padding=pad)
        y = F.group_norm(y, 2, sd[f"{name}.conv.norm.weight"], sd[f"{name}.conv.norm.bias"])
        return F.silu(y)

    def bn(name, v):
        mean, var = sd[f"{name}.running_mean"].clone(), sd[f"{name}.running_var"].clone()
        return F.batch_norm(v, mean, var, sd[f"{name}.weight"], sd[f"{name}.bias"], training)

    def block(name, v):
        b = f"{name}.block"
        d = v.shape[1]
        u = bn(f"{b}.norm1", v)
        a = F.gelu(conv(f"{b}.attn.proj_1", u))
        g = f"{b}.attn.spatial_gating_unit"
        att = conv(f"{g}.conv0", a, padding=2, groups=d)
        att = conv(f"{g}.conv_spatial", att, padding=9, dilation=3, groups=d)
        att = conv(f"{g}.conv1", att)
        if model_type == "tau":
            se = F.relu(F.linear(a.mean(dim=(2, 3)), sd[f"{g}.fc.0.weight"]))
            se = torch.sigmoid(F.linear(se, sd[f"{g}.fc.2.weight"]))
            gated = se[:, :, None, None] * att * a
        else:
            gated = torch.sigmoid(att[:, d:]) * att[:, :d]
        v = v + sd[f"{b}.layer_scale_1"][:, None, None] * (conv(f"{b}.attn.proj_2", gated) + u)
        m = conv(f"{b}.mlp.fc1", bn(f"{b}.norm2", v))
        m = F.gelu(conv(f"{b}.mlp.dwconv.dwconv", m, padding=1, groups=m.shape[1]))
        v = v + sd[f"{b}.layer_scale_2"][:, None, None] * conv(f"{b}.mlp.fc2", m)
        if f"{name}.reduction.weight" in sd:
            v = conv(f"{name}.reduction", v)
        return v

    b, t, c, h, w = x.shape
    samplings = [False, True] * (n_s // 2)
    z = x.reshape(b * t, c, h, w)
    skip = z = convsc("enc.enc.0", z, k_enc, down=samplings[0])
    for i in range(1, n_s):
        z = convsc(f"enc.enc.{i}", z, k_enc, down=samplings[i])
    hs, hh, ww = z.shape[1:]
    z = z.reshape(b, t * hs, hh, ww)
    for i in range(n_t):
        z = block(f"hid.enc.{i}", z)
    z = z.reshape(b * t, hs, hh, ww)
    up = list(reversed(samplings))
    for i in range(n_s - 1):
        z = convsc(f"dec.dec.{i}", z, k_dec, up=up[i])
    z = convsc(f"dec.dec.{n_s - 1}", z + skip, k_dec, up=up[-1])
    return conv("dec.readout", z).reshape(b, t, c, h, w)


@pytest.mark.parametrize("model_type", ["gSTA", "tau"])
def test_core_has_openstls_keys_and_shapes(model_type):
    core = SimVPCore((2, 2, 8, 8), model_type=model_type, **SMALL)
    own = {k: tuple(v.shape) for k, v in core.state_dict().items()}
    assert own == _expected(model_type)
    # the forecaster's attribute is that module
    net = (SimVP if model_type == "gSTA" else TAU)(frames=2, **SMALL)
    assert {k: tuple(v.shape) for k, v in net.core.state_dict().items()} == own


@pytest.mark.parametrize("model_type", ["gSTA", "tau"])
@pytest.mark.parametrize("training", [False, True])
def test_openstl_state_dict_loads_strictly_and_gives_openstls_output(model_type, training):
    sd = _openstl_state_dict(model_type)
    net = SimVP(frames=2, model_type=model_type, **SMALL).double()
    net.core.load_state_dict(sd, strict=True)
    net.train(training)
    x = torch.rand(3, 2, 2, 8, 8, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    y = net.core(x)
    assert y.shape == x.shape
    ref = _reference(sd, x, model_type.lower(), n_s=2, n_t=3, training=training)
    torch.testing.assert_close(y, ref, rtol=1e-10, atol=1e-10)
    assert y.abs().max() > 1.0  # raw: no activation bounds it


def test_core_output_by_hand():
    """One frame, 2 channels, 4 x 4 grid, 1 x 1 kernels; every weight 0 but identity encoder
    layer 0, decoder layer 1 and readout (readout bias (0.5, -0.25)), GroupNorm scales 1.

    Encoder layer 1 and the translator then give 0 (a zero convolution normalizes to its bias 0;
    the translator's blocks are residual, with zero branches), decoder layer 0 too, so the
    decoder's last layer reads only the skip ``e_1 = SiLU(GN(x))``. A checkerboard ``c = +-1``
    input ``x_0 = 0.5 + 0.25 c`` normalizes to ``c`` (GroupNorm(2) of 2 channels: each channel
    over its 16 cells), ``x_1 = 0.25 - 0.125 c`` to ``-c``; a second GroupNorm again gives
    ``+-1``, so the output is ``SiLU(c) + 0.5`` and ``SiLU(-c) - 0.25`` (to GroupNorm's eps):
    ``SiLU(1) = 1 / (1 + e^-1) = 0.7311``, ``SiLU(-1) = -0.2689``.
    """
    core = SimVPCore(
        (1, 2, 4, 4),
        hid_S=2,
        hid_T=2,
        N_S=2,
        N_T=2,
        mlp_ratio=2.0,
        spatio_kernel_enc=1,
        spatio_kernel_dec=1,
    ).eval()
    sd = {k: torch.zeros_like(v) for k, v in core.state_dict().items()}
    eye = torch.eye(2).reshape(2, 2, 1, 1)
    for name in ("enc.enc.0.conv", "dec.dec.1.conv"):
        sd[f"{name}.conv.weight"] = eye.clone()
        sd[f"{name}.norm.weight"] = torch.ones(2)
    for key in sd:
        if key.endswith("running_var"):
            sd[key] = torch.ones_like(sd[key])
    sd["dec.readout.weight"] = eye.clone()
    sd["dec.readout.bias"] = torch.tensor([0.5, -0.25])
    core.load_state_dict(sd, strict=True)
    c = torch.tensor([[1.0, -1.0] * 2, [-1.0, 1.0] * 2] * 2)  # checkerboard (4, 4)
    x = torch.stack([0.5 + 0.25 * c, 0.25 - 0.125 * c]).reshape(1, 1, 2, 4, 4)
    y = core(x)[0, 0]
    silu = lambda v: v / (1 + math.exp(-v))  # noqa: E731
    assert silu(1.0) == pytest.approx(0.7311, abs=1e-4)
    expected = torch.where(c > 0, silu(1.0) + 0.5, silu(-1.0) + 0.5)
    torch.testing.assert_close(y[0], expected, atol=2e-3, rtol=0)
    expected = torch.where(c > 0, silu(-1.0) - 0.25, silu(1.0) - 0.25)
    torch.testing.assert_close(y[1], expected, atol=2e-3, rtol=0)


# The forecaster: time indexing and rollout


def _lively_net(frames, seed=0, **kw):
    torch.manual_seed(seed)
    net = SimVP(frames=frames, **{**SMALL, **kw}).double().eval()
    with torch.no_grad():
        net.readout.weight.normal_(0.0, 0.5)
        for name, p in net.named_parameters():
            if "layer_scale" in name:
                p.fill_(0.5)
    return net


def _masses(t, seed=0, h=8):
    raw = torch.rand(2, t, 2, h, h, generator=torch.Generator().manual_seed(seed))
    return (raw / raw.sum(dim=2, keepdim=True).clamp_min(1.0)).double()


def _head(net, window, base):
    """The output head over ``core(window)`` with ``base (B, 2, H, W)``: ``(B, F, 2, H, W)``."""
    from dpocc.models.base import output_masses

    raw = net.core(window)
    return output_masses(raw, base.unsqueeze(1).expand_as(raw), net.output)


def _count_calls(net):
    calls = []
    net.core.register_forward_hook(lambda *_: calls.append(1))
    return calls


def test_teacher_forcing_is_lead_zero_of_the_window_before_each_frame():
    net = _lively_net(frames=3)
    masses = _masses(6)
    calls = _count_calls(net)
    with torch.no_grad():
        pred = net(masses).masses
        assert len(calls) == 5  # outputs 1..5, one call each
        assert not pred[:, 0].any()  # output 0: the vacuous mass
        vacuous = torch.zeros_like(masses[:, 0])
        for t in range(1, 6):
            window = torch.stack([masses[:, i] if i >= 0 else vacuous for i in range(t - 3, t)], 1)
            expected = _head(net, window, masses[:, t - 1])[:, 0]
            torch.testing.assert_close(pred[:, t], expected, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("output", ["residual", "paper"])
def test_block_rollout_is_openstls_5_to_15(output):
    """Stage 2 of the paper: 5 frames in, 15 out in three calls on the previous 5 outputs."""
    net = _lively_net(frames=5, output=output)
    if output == "paper":
        with torch.no_grad():
            net.readout.bias.fill_(0.3)
    masses = _masses(20)
    calls = _count_calls(net)
    with torch.no_grad():
        pred = net(masses, extrap_start=5).masses
        assert len(calls) == 4 + 3  # the teacher-forced outputs 1..4, then three blocks
        forced = net(masses).masses
        torch.testing.assert_close(pred[:, :6], forced[:, :6], rtol=0, atol=0)
        inputs, base = masses[:, 0:5], masses[:, 4]
        for start in (5, 10, 15):
            block = _head(net, inputs, base)
            torch.testing.assert_close(pred[:, start : start + 5], block, rtol=1e-12, atol=1e-12)
            inputs, base = block, block[:, -1]  # its own 5 outputs are the next input


def test_block_rollout_truncates_the_last_block():
    net = _lively_net(frames=3)
    masses = _masses(9)
    with torch.no_grad():
        pred = net(masses, extrap_start=4).masses  # blocks 4-6, 7-8 (of 7-9)
        first = _head(net, masses[:, 1:4], masses[:, 3])
        second = _head(net, first, first[:, -1])
    torch.testing.assert_close(pred[:, 4:7], first, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(pred[:, 7:9], second[:, :2], rtol=1e-12, atol=1e-12)


def test_step_rollout_feeds_one_output_at_a_time():
    net = _lively_net(frames=3, rollout="step")
    masses = _masses(8)
    calls = _count_calls(net)
    with torch.no_grad():
        pred = net(masses, extrap_start=4).masses
        assert len(calls) == 7
        seen = [masses[:, i] for i in range(4)]
        for t in range(4, 8):
            expected = _head(net, torch.stack(seen[t - 3 : t], 1), seen[t - 1])[:, 0]
            torch.testing.assert_close(pred[:, t], expected, rtol=1e-12, atol=1e-12)
            seen.append(pred[:, t])


def test_untrained_network_repeats_the_latest_frame_of_each_window():
    torch.manual_seed(0)
    net = TAU(frames=3, **SMALL)
    masses = _masses(9).float()
    with torch.no_grad():
        pred = net(masses, extrap_start=3).masses

    def persist(frame):
        return (frame + RESIDUAL_FLOOR) / (1 + 3 * RESIDUAL_FLOOR)

    for t in (1, 2, 3, 4, 5):  # teacher forced (1, 2), then the block 3-5 from frame 2
        base = masses[:, min(t - 1, 2)]
        torch.testing.assert_close(pred[:, t], persist(base), atol=1e-6, rtol=1e-5)
    for t in (6, 7, 8):  # the block 6-8 from output 5
        torch.testing.assert_close(pred[:, t], persist(pred[:, 5]), atol=1e-6, rtol=1e-5)


def test_checkpointing_counts_each_batch_once_in_the_batch_norm_statistics():
    plain = _lively_net(frames=2).train()
    ckpt = _lively_net(frames=2, checkpoint=True).train()
    ckpt.load_state_dict(plain.state_dict())
    masses = _masses(5)
    for net in (plain, ckpt):
        net(masses, extrap_start=2).masses.square().sum().backward()
    for (name, a), b in zip(plain.named_buffers(), ckpt.buffers(), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0, msg=name)
    # one per call: output 1, then the blocks 2-3 and 4
    assert plain.core.hid.enc[0].block.norm1.num_batches_tracked == 3


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"N_S": 3}, "N_S must be even"),
        ({"hid_S": 5}, "hid_S must be even"),
        ({"N_T": 1}, "N_T must be at least 2"),
        ({"model_type": "swin"}, r"model_type must be one of \['gSTA', 'tau'\], got 'swin'"),
        ({"rollout": "all"}, "rollout must be one of"),
        ({"mlp_ratio": 1}, "mlp_ratio must be a number > 1"),
        ({"drop_path": 1.0}, r"drop_path must be a number in \[0, 1\)"),
        ({"spatio_kernel_enc": 4}, "spatio_kernel_enc must be an odd int"),
        ({"frames": 0}, "frames must be an int >= 1"),
    ],
)
def test_bad_arguments_name_the_field(kwargs, message):
    with pytest.raises(ValueError, match=message):
        SimVP(**kwargs)


def test_grid_checks():
    net = SimVP(frames=2, height=8, width=8, **SMALL)
    assert net.downsampling == 2 and SimVP(N_S=6).downsampling == 8
    with pytest.raises(ValueError, match="height x width = 8 x 8, got 16 x 16"):
        net(_masses(3, h=16).float())
    with pytest.raises(ValueError, match="divisible by downsampling = 2"):
        SimVP(frames=2, **SMALL)(_masses(3, h=9).float())
    assert SimVP(model_type="TAU").model_type == "tau"  # case-insensitive, as in OpenSTL
    assert TAU().model_type == "tau" and SimVP().model_type == "gSTA"


# Sizes


def _count(model):
    return sum(p.numel() for p in model.parameters())


def _formula(t, hs, ht, n_s, n_t, tau, c=2, k=3, ratio=8):
    """Parameters from the layer formulas of the module docstring."""
    enc = (c * k * k + 1) * hs + 2 * hs + (n_s - 1) * ((hs * k * k + 1) * hs + 2 * hs)
    ups = n_s // 2
    dec = ups * ((hs * k * k + 1) * 4 * hs + 2 * hs)
    dec += (n_s - ups) * ((hs * k * k + 1) * hs + 2 * hs) + hs * c + c

    def block(d):
        m = int(d * ratio)
        gate = d * d + d + 2 * d * (d // max(d // 16, 4)) if tau else 2 * d * d + 2 * d
        return 6 * d + 2 * (d * d + d) + 26 * d + 50 * d + gate + (d * m + m) + 10 * m + m * d + d

    widths = [t * hs, *([ht] * (n_t - 1)), t * hs]
    hid = sum(
        block(widths[i])
        + (widths[i] * widths[i + 1] + widths[i + 1]) * (widths[i] != widths[i + 1])
        for i in range(n_t)
    )
    return enc + dec + hid


@pytest.mark.parametrize(
    ("cls", "paper", "demo", "tiny"),
    [(SimVP, 1_752_898, 127_762, 38_010), (TAU, 1_695_010, 125_290, 37_358)],
)
def test_parameter_counts_of_the_three_sizes(cls, paper, demo, tiny):
    tau = cls is TAU
    for (hs, ht), n in zip(((32, 128), (8, 32), (4, 16)), (paper, demo, tiny), strict=True):
        assert _count(cls(hid_S=hs, hid_T=ht, N_S=4, N_T=4)) == n
        assert _formula(5, hs, ht, 4, 4, tau) == n
