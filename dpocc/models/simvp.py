"""SimVP with the gSTA translator (Tan et al. 2022) and TAU (Tan et al. 2023): recurrent-free.

The network, :class:`SimVPCore`, computes the function of OpenSTL's ``SimVP_Model``
(``openstl/models/simvp_model.py``, ``openstl/modules/simvp_modules.py``) for ``model_type``
``"gSTA"`` and ``"tau"``, with OpenSTL's submodule names, so that
``core.load_state_dict(openstl_model.state_dict())`` works strictly. It maps ``T`` frames to
``T`` frames in one pass, ``x (B, T, C, H, W) -> y (B, T, C, H, W)``, all unitless:

* **Encoder** ``enc``: ``N_S`` ConvSC layers applied to every frame on its own; a ConvSC is a
  ``k x k`` convolution (``k = spatio_kernel_enc``), ``GroupNorm(2)``, SiLU; layers 1, 3, 5 ...
  (every second one, counting from 0) have stride 2, so the latent grid is
  ``H / 2**(N_S / 2) x W / 2**(N_S / 2)`` with ``hid_S`` channels. The first layer's output
  ``e_1`` (full resolution) is kept for the skip.
* **Translator** ``hid``: the ``T`` latent frames are folded into ``T * hid_S`` channels and go
  through ``N_T`` blocks; block 0 works on ``T * hid_S`` channels and reduces them to ``hid_T``
  with a 1 x 1 convolution, the middle blocks work on ``hid_T``, the last one works on
  ``hid_T`` and expands back to ``T * hid_S``. Each block, on ``d`` channels:
  ``x = x + s_1 * A(BN_1(x))``, ``x = x + s_2 * MLP(BN_2(x))`` with per-channel layer scales
  ``s_1, s_2`` (start 0.01), ``MLP = fc_2(drop(GELU(DW_3x3(fc_1(.)))))``, ``fc_1: d ->
  mlp_ratio * d`` and ``fc_2`` back (1 x 1), and ``A(u) = proj_2(G(GELU(proj_1(u)))) + u``. The
  gate ``G`` of gSTA is large-kernel attention gated by a sigmoid: ``a = DW_7x7,dil3(DW_5x5(v))``
  (a 21-cell receptive field, depthwise), ``[f, g] = conv1(a)`` (1 x 1, ``2 d`` channels),
  ``G(v) = sigmoid(g) * f``. TAU's ``G(v) = SE(v) * conv1(a) * v`` with ``conv1`` of ``d``
  channels and the squeeze-and-excitation ``SE(v) = sigmoid(W_2 relu(W_1 mean_HW(v)))`` over
  the folded channels (``W_1: d -> d // max(d // 16, 4)``, no biases).
* **Decoder** ``dec``: ``N_S`` ConvSC layers, those at the mirrored positions upsampling by a
  convolution to ``4 hid_S`` channels and a PixelShuffle(2) (``k = spatio_kernel_dec``); the
  last layer reads its input plus ``e_1``; a 1 x 1 ``readout`` gives ``C`` channels, the raw
  output (no activation). Output frame ``j`` adds the skip of input frame ``j``.

Stochastic depth (``drop_path``) scales each residual branch per sample; OpenSTL's rates
``linspace(0.01, drop_path, N_T)`` for the first ``N_T - 1`` blocks and ``drop_path`` for the
last (the same here when ``drop_path > 0``; docs/decisions.md, "SimVP and TAU").

:class:`SimVP` and :class:`TAU` wrap the core in the :class:`~dpocc.models.base.Forecaster`
interface: masses ``(B, T, 2, H, W)`` in, output ``t`` the estimate of frame ``t`` from frames
``< t``. With ``F = frames`` (the core's ``T``, 5: the paper's input length), output ``t`` of
teacher forcing is lead 0 of the core applied to the window of frames ``t - F .. t - 1``
(frames before 0 vacuous, all mass on the unknown set); output 0 is the vacuous mass. With
``extrap_start = s`` the outputs before ``max(s, 1)`` are the teacher-forced ones, then
(``rollout="block"``, OpenSTL's) the core maps the window ending at frame ``s - 1`` to the
outputs ``s .. s + F - 1`` and its own outputs, ``F`` at a time, to the next ``F`` (5 -> 15:
three calls), or (``rollout="step"``) each output is lead 0 of the window of the latest ``F``
frames and outputs. docs/models.md, "SimVP and TAU", has the reasons.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as nnf
from torch import Tensor, nn
from torch.utils.checkpoint import checkpoint as _checkpoint

from dpocc.models.base import Forecaster, Prediction, check_output, compute_dtype, output_masses
from dpocc.models.recurrent import check_positive_int

__all__ = ["MODEL_TYPES", "ROLLOUTS", "TAU", "SimVP", "SimVPCore"]

MODEL_TYPES = ("gSTA", "tau")
"""The translators: OpenSTL's ``model_type`` values (compared case-insensitively, as there)."""
ROLLOUTS = ("block", "step")
"""How predictions are fed back when extrapolating (:class:`SimVP`)."""
ATTENTION_KERNEL = 21
"""Receptive field of the large-kernel attention in latent cells (OpenSTL's fixed value)."""
ATTENTION_DILATION = 3
"""Dilation of its second depthwise convolution (OpenSTL's fixed value)."""
LAYER_SCALE_INIT = 1e-2
"""Initial value of the per-channel layer scales (OpenSTL's ``init_value``)."""


# --------------------------------------------------------------------------------------------
# Building blocks, named as in OpenSTL (their state-dict keys are the point)


class _BatchNorm2d(nn.BatchNorm2d):
    """``nn.BatchNorm2d`` (same parameters and buffers) that leaves its running statistics alone
    while ``frozen_stats`` is set: the recomputation of an activation checkpoint must not count
    a batch twice."""

    frozen_stats = False

    def forward(self, x: Tensor) -> Tensor:
        if self.training and self.frozen_stats:  # batch statistics, running ones on copies
            mean, var = self.running_mean.clone(), self.running_var.clone()
            return nnf.batch_norm(x, mean, var, self.weight, self.bias, True, 0.1, self.eps)
        return super().forward(x)


class DropPath(nn.Module):
    """Stochastic depth: in training, zero a sample's residual branch with probability ``p`` and
    scale the kept ones by ``1 / (1 - p)``; the identity in evaluation. No parameters."""

    def __init__(self, p: float) -> None:
        super().__init__()
        self.p = float(p)

    def forward(self, x: Tensor) -> Tensor:
        if not self.training or self.p == 0.0:
            return x
        keep = 1.0 - self.p
        shape = (x.shape[0],) + (1,) * (x.ndim - 1)
        return x * x.new_empty(shape).bernoulli_(keep).div_(keep)


class BasicConv2d(nn.Module):
    """Convolution (or convolution to ``4 c_out`` channels and PixelShuffle(2)), GroupNorm(2),
    SiLU. ``(N, c_in, H, W) -> (N, c_out, H', W')``."""

    def __init__(
        self, c_in: int, c_out: int, kernel_size: int, stride: int, padding: int, upsampling: bool
    ) -> None:
        super().__init__()
        if upsampling:
            self.conv = nn.Sequential(
                nn.Conv2d(c_in, c_out * 4, kernel_size, stride=1, padding=padding),
                nn.PixelShuffle(2),
            )
        else:
            self.conv = nn.Conv2d(c_in, c_out, kernel_size, stride=stride, padding=padding)
        self.norm = nn.GroupNorm(2, c_out)
        self.act = nn.SiLU()
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.trunc_normal_(m.weight, std=0.02)
                nn.init.zeros_(m.bias)

    def forward(self, x: Tensor) -> Tensor:
        return self.act(self.norm(self.conv(x)))


class ConvSC(nn.Module):
    """One encoder or decoder layer: :class:`BasicConv2d` with stride 2 (``downsampling``), a
    2x PixelShuffle (``upsampling``) or neither; padding ``(k - stride + 1) // 2``."""

    def __init__(
        self,
        c_in: int,
        c_out: int,
        kernel_size: int,
        downsampling: bool = False,
        upsampling: bool = False,
    ) -> None:
        super().__init__()
        stride = 2 if downsampling else 1
        padding = (kernel_size - stride + 1) // 2
        self.conv = BasicConv2d(c_in, c_out, kernel_size, stride, padding, upsampling)

    def forward(self, x: Tensor) -> Tensor:
        return self.conv(x)


def _samplings(n: int) -> list[bool]:
    """Which of ``n`` (even) encoder layers downsample: False, True, False, True, ..."""
    return [i % 2 == 1 for i in range(n)]


class Encoder(nn.Module):
    """``(N, C, H, W) -> (latent (N, hid_S, H / 2**(N_S/2), W / 2**(N_S/2)), e_1 (N, hid_S, H,
    W))``."""

    def __init__(self, c_in: int, c_hid: int, n_s: int, kernel_size: int) -> None:
        super().__init__()
        self.enc = nn.Sequential(
            *(
                ConvSC(c_in if i == 0 else c_hid, c_hid, kernel_size, downsampling=s)
                for i, s in enumerate(_samplings(n_s))
            )
        )

    def forward(self, x: Tensor) -> tuple[Tensor, Tensor]:
        first = self.enc[0](x)
        latent = first
        for layer in self.enc[1:]:
            latent = layer(latent)
        return latent, first


class Decoder(nn.Module):
    """``(latent (N, hid_S, H', W'), e_1 (N, hid_S, H, W)) -> raw (N, C, H, W)``."""

    def __init__(self, c_hid: int, c_out: int, n_s: int, kernel_size: int) -> None:
        super().__init__()
        self.dec = nn.Sequential(
            *(ConvSC(c_hid, c_hid, kernel_size, upsampling=s) for s in reversed(_samplings(n_s)))
        )
        self.readout = nn.Conv2d(c_hid, c_out, 1)

    def forward(self, hid: Tensor, skip: Tensor) -> Tensor:
        for layer in self.dec[:-1]:
            hid = layer(hid)
        return self.readout(self.dec[-1](hid + skip))


def _init_block_weights(module: nn.Module) -> None:
    """OpenSTL's initialization inside a gSTA block: convolutions ``N(0, 2 / fan_out)``, linear
    layers truncated ``N(0, 0.02^2)``, zero biases."""
    for m in module.modules():
        if isinstance(m, nn.Conv2d):
            fan_out = m.kernel_size[0] * m.kernel_size[1] * m.out_channels // m.groups
            nn.init.normal_(m.weight, 0.0, math.sqrt(2.0 / fan_out))
            if m.bias is not None:
                nn.init.zeros_(m.bias)
        elif isinstance(m, nn.Linear):
            nn.init.trunc_normal_(m.weight, std=0.02)
            if m.bias is not None:
                nn.init.zeros_(m.bias)


def _large_kernel(dim: int, out: int) -> tuple[nn.Conv2d, nn.Conv2d, nn.Conv2d]:
    """The depthwise 5 x 5, depthwise 7 x 7 dilated by 3, and 1 x 1 (``dim -> out``)
    convolutions of the large-kernel attention (OpenSTL's sizes for kernel 21, dilation 3)."""
    d = ATTENTION_DILATION
    d_k = 2 * d - 1
    dd_k = ATTENTION_KERNEL // d + ((ATTENTION_KERNEL // d) % 2 - 1)
    conv0 = nn.Conv2d(dim, dim, d_k, padding=(d_k - 1) // 2, groups=dim)
    conv_spatial = nn.Conv2d(dim, dim, dd_k, padding=d * (dd_k - 1) // 2, groups=dim, dilation=d)
    return conv0, conv_spatial, nn.Conv2d(dim, out, 1)


class AttentionModule(nn.Module):
    """gSTA's gate: ``[f, g] = conv1(conv_spatial(conv0(v)))``, ``sigmoid(g) * f``. Shape kept."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.conv0, self.conv_spatial, self.conv1 = _large_kernel(dim, 2 * dim)

    def forward(self, v: Tensor) -> Tensor:
        f, g = self.conv1(self.conv_spatial(self.conv0(v))).chunk(2, dim=1)
        return torch.sigmoid(g) * f


class TemporalAttentionModule(nn.Module):
    """TAU's gate: ``SE(v) * conv1(conv_spatial(conv0(v))) * v``. Shape kept."""

    def __init__(self, dim: int, reduction: int = 16) -> None:
        super().__init__()
        self.conv0, self.conv_spatial, self.conv1 = _large_kernel(dim, dim)
        self.reduction = max(dim // reduction, 4)
        self.avg_pool = nn.AdaptiveAvgPool2d(1)
        self.fc = nn.Sequential(
            nn.Linear(dim, dim // self.reduction, bias=False),
            nn.ReLU(),
            nn.Linear(dim // self.reduction, dim, bias=False),
            nn.Sigmoid(),
        )

    def forward(self, v: Tensor) -> Tensor:
        b, c = v.shape[:2]
        se = self.fc(self.avg_pool(v).reshape(b, c)).reshape(b, c, 1, 1)
        return se * self.conv1(self.conv_spatial(self.conv0(v))) * v


class SpatialAttention(nn.Module):
    """``A(u) = proj_2(G(GELU(proj_1(u)))) + u`` with gSTA's gate. Shape kept."""

    gate = AttentionModule

    def __init__(self, d_model: int) -> None:
        super().__init__()
        self.proj_1 = nn.Conv2d(d_model, d_model, 1)
        self.activation = nn.GELU()
        self.spatial_gating_unit = self.gate(d_model)
        self.proj_2 = nn.Conv2d(d_model, d_model, 1)

    def forward(self, u: Tensor) -> Tensor:
        return self.proj_2(self.spatial_gating_unit(self.activation(self.proj_1(u)))) + u


class TemporalAttention(SpatialAttention):
    """``A(u)`` with TAU's gate."""

    gate = TemporalAttentionModule


class DWConv(nn.Module):
    """Depthwise 3 x 3 convolution with bias. Shape kept."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dwconv = nn.Conv2d(dim, dim, 3, 1, 1, groups=dim)

    def forward(self, x: Tensor) -> Tensor:
        return self.dwconv(x)


class MixMlp(nn.Module):
    """``fc2(drop(GELU(dwconv(fc1(x)))))``, then dropout; ``dim -> hidden -> dim``."""

    def __init__(self, dim: int, hidden: int, drop: float) -> None:
        super().__init__()
        self.fc1 = nn.Conv2d(dim, hidden, 1)
        self.dwconv = DWConv(hidden)
        self.act = nn.GELU()
        self.fc2 = nn.Conv2d(hidden, dim, 1)
        self.drop = nn.Dropout(drop)

    def forward(self, x: Tensor) -> Tensor:
        return self.drop(self.fc2(self.drop(self.act(self.dwconv(self.fc1(x))))))


class GASubBlock(nn.Module):
    """A gSTA block on ``dim`` channels (module docstring). Shape kept."""

    attention = SpatialAttention

    def __init__(self, dim: int, mlp_ratio: float, drop: float, drop_path: float) -> None:
        super().__init__()
        self.norm1 = _BatchNorm2d(dim)
        self.attn = SpatialAttention(dim)
        self.drop_path = DropPath(drop_path) if drop_path > 0.0 else nn.Identity()
        self.norm2 = _BatchNorm2d(dim)
        self.mlp = MixMlp(dim, int(dim * mlp_ratio), drop)
        self.layer_scale_1 = nn.Parameter(torch.full((dim,), LAYER_SCALE_INIT))
        self.layer_scale_2 = nn.Parameter(torch.full((dim,), LAYER_SCALE_INIT))
        _init_block_weights(self)
        if self.attention is not SpatialAttention:
            # As in OpenSTL, TAU's attention replaces gSTA's after the initialization above: it
            # keeps PyTorch's default initialization.
            self.attn = self.attention(dim)

    def forward(self, x: Tensor) -> Tensor:
        x = x + self.drop_path(self.layer_scale_1[:, None, None] * self.attn(self.norm1(x)))
        return x + self.drop_path(self.layer_scale_2[:, None, None] * self.mlp(self.norm2(x)))


class TAUSubBlock(GASubBlock):
    """A TAU block: a gSTA block with :class:`TemporalAttention`."""

    attention = TemporalAttention


class MetaBlock(nn.Module):
    """A translator block on ``c_in`` channels, then a 1 x 1 ``reduction`` to ``c_out`` when
    they differ. ``(N, c_in, H, W) -> (N, c_out, H, W)``."""

    def __init__(
        self,
        c_in: int,
        c_out: int,
        model_type: str,
        mlp_ratio: float,
        drop: float,
        drop_path: float,
    ) -> None:
        super().__init__()
        self.in_channels, self.out_channels = c_in, c_out
        block = TAUSubBlock if model_type == "tau" else GASubBlock
        self.block = block(c_in, mlp_ratio, drop, drop_path)
        if c_in != c_out:
            self.reduction = nn.Conv2d(c_in, c_out, 1)

    def forward(self, x: Tensor) -> Tensor:
        z = self.block(x)
        return z if self.in_channels == self.out_channels else self.reduction(z)


def drop_path_rates(n_t: int, drop_path: float) -> list[float]:
    """Stochastic-depth rate of each of the ``n_t`` translator blocks: OpenSTL's
    ``linspace(0.01, drop_path, n_t)`` for all but the last, ``drop_path`` for the last; all 0
    when ``drop_path`` is 0 (OpenSTL's first rate is 0.01 even then)."""
    if drop_path == 0.0:
        return [0.0] * n_t
    rates = torch.linspace(1e-2, drop_path, n_t).tolist()
    return [*rates[:-1], float(drop_path)]


class MidMetaNet(nn.Module):
    """The translator: ``(B, T, hid_S, H', W') -> (B, T, hid_S, H', W')`` through ``N_T`` blocks
    on the frames folded into channels."""

    def __init__(
        self,
        channel_in: int,
        channel_hid: int,
        n_t: int,
        model_type: str,
        mlp_ratio: float,
        drop: float,
        drop_path: float,
    ) -> None:
        super().__init__()
        rates = drop_path_rates(n_t, drop_path)
        widths = [channel_in, *([channel_hid] * (n_t - 1)), channel_in]
        self.enc = nn.Sequential(
            *(
                MetaBlock(widths[i], widths[i + 1], model_type, mlp_ratio, drop, rates[i])
                for i in range(n_t)
            )
        )

    def forward(
        self, z: Tensor, memory_format: torch.memory_format = torch.contiguous_format
    ) -> Tensor:
        b, t, c, h, w = z.shape
        y = self.enc(z.reshape(b, t * c, h, w).contiguous(memory_format=memory_format))
        return y.reshape(b, t, c, h, w)


class SimVPCore(nn.Module):
    """OpenSTL's ``SimVP_Model`` for ``model_type`` gSTA or tau: ``x (B, T, C, H, W) -> raw
    (B, T, C, H, W)`` (module docstring), its parameters under OpenSTL's names.

    Args:
        in_shape: ``(T, C, H, W)``: frames per call, channels, grid (``H`` and ``W`` divisible
            by ``2**(N_S / 2)``; the weights do not depend on them).
        hid_S, hid_T, N_S, N_T, model_type, mlp_ratio, drop, drop_path, spatio_kernel_enc,
        spatio_kernel_dec: OpenSTL's hyperparameters (:class:`SimVP`).
        channels_last: run the convolutions on NHWC tensors (same function; not a parameter).
    """

    def __init__(
        self,
        in_shape: tuple[int, int, int, int],
        hid_S: int = 16,
        hid_T: int = 256,
        N_S: int = 4,
        N_T: int = 4,
        model_type: str = "gSTA",
        mlp_ratio: float = 8.0,
        drop: float = 0.0,
        drop_path: float = 0.0,
        spatio_kernel_enc: int = 3,
        spatio_kernel_dec: int = 3,
        channels_last: bool = False,
    ) -> None:
        super().__init__()
        t, c, _, _ = in_shape
        self.in_shape = tuple(int(v) for v in in_shape)
        self.memory_format = torch.channels_last if channels_last else torch.contiguous_format
        self.enc = Encoder(c, hid_S, N_S, spatio_kernel_enc)
        self.dec = Decoder(hid_S, c, N_S, spatio_kernel_dec)
        self.hid = MidMetaNet(t * hid_S, hid_T, N_T, model_type.lower(), mlp_ratio, drop, drop_path)

    def forward(self, x: Tensor) -> Tensor:
        """``x (B, T, C, H, W) -> (B, T, C, H, W)``, OpenSTL's raw output (no activation)."""
        b, t, c, h, w = x.shape
        frames = x.reshape(b * t, c, h, w).contiguous(memory_format=self.memory_format)
        latent, skip = self.enc(frames)
        z = self.hid(latent.reshape(b, t, *latent.shape[1:]), self.memory_format)
        hid = z.reshape(b * t, *z.shape[2:]).contiguous(memory_format=self.memory_format)
        return self.dec(hid, skip).reshape(b, t, c, h, w)


# --------------------------------------------------------------------------------------------
# The forecasters


def _check_choice(value: object, choices: tuple[str, ...], field: str, owner: str) -> str:
    folded = {c.lower(): c for c in choices}
    if not isinstance(value, str) or value.lower() not in folded:
        raise ValueError(f"{owner}: {field} must be one of {list(choices)}, got {value!r}")
    return folded[value.lower()]


def _check_rate(value: object, field: str, owner: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not 0 <= value < 1:
        raise ValueError(f"{owner}: {field} must be a number in [0, 1), got {value!r}")
    return float(value)


class SimVP(Forecaster):
    """SimVP (gSTA translator by default) as a :class:`~dpocc.models.base.Forecaster`.

    Args:
        frames: frames per core call ``F`` (OpenSTL's ``pre_seq_length``, the ``T`` of its
            ``in_shape``): the paper's 5 input frames. The translator's width depends on it, so
            both stages use the same.
        height, width: the grid in cells, or None for any grid divisible by ``downsampling``
            (the configs' null: the dataset's grid). The weights do not depend on it.
        hid_S: channels of the encoder and decoder (even: GroupNorm with 2 groups).
        hid_T: channels of the translator's middle blocks.
        N_S: encoder (and decoder) layers, even; ``downsampling = 2**(N_S / 2)``.
        N_T: translator blocks, at least 2.
        model_type: ``"gSTA"`` or ``"tau"`` (case-insensitive).
        mlp_ratio: width of the blocks' MLP relative to their channels (> 1).
        drop: dropout in the MLP.
        drop_path: stochastic depth of the last block (:func:`drop_path_rates`).
        spatio_kernel_enc, spatio_kernel_dec: kernel sizes of the encoder and decoder (odd).
        rollout: ``"block"`` (OpenSTL's) or ``"step"``: how outputs are fed back when
            extrapolating (module docstring).
        channels_last: NHWC convolutions (same function).
        checkpoint: recompute each core call in the backward pass (same function, less memory).
        output: the output head, ``"residual"`` (default: corrections of the log-masses of the
            latest frame of the window, the readout starting at zero) or ``"paper"``.

    Attributes:
        core: the :class:`SimVPCore`, whose ``state_dict`` is OpenSTL's ``SimVP_Model``'s.
    """

    default_model_type = "gSTA"

    def __init__(
        self,
        frames: int = 5,
        height: int | None = None,
        width: int | None = None,
        hid_S: int = 16,
        hid_T: int = 256,
        N_S: int = 4,
        N_T: int = 4,
        model_type: str | None = None,
        mlp_ratio: float = 8.0,
        drop: float = 0.0,
        drop_path: float = 0.0,
        spatio_kernel_enc: int = 3,
        spatio_kernel_dec: int = 3,
        rollout: str = "block",
        channels_last: bool = True,
        checkpoint: bool = False,
        output: str = "residual",
    ) -> None:
        super().__init__()
        name = type(self).__name__
        self.frames = check_positive_int(frames, "frames", name)
        self.height = None if height is None else check_positive_int(height, "height", name)
        self.width = None if width is None else check_positive_int(width, "width", name)
        hid_S = check_positive_int(hid_S, "hid_S", name)
        if hid_S % 2:
            raise ValueError(f"{name}: hid_S must be even (GroupNorm with 2 groups), got {hid_S}")
        hid_T = check_positive_int(hid_T, "hid_T", name)
        N_S = check_positive_int(N_S, "N_S", name)
        if N_S % 2:
            raise ValueError(f"{name}: N_S must be even (every second layer halves), got {N_S}")
        N_T = check_positive_int(N_T, "N_T", name)
        if N_T < 2:
            raise ValueError(f"{name}: N_T must be at least 2, got {N_T}")
        if isinstance(mlp_ratio, bool) or not isinstance(mlp_ratio, int | float) or mlp_ratio <= 1:
            raise ValueError(f"{name}: mlp_ratio must be a number > 1, got {mlp_ratio!r}")
        model_type = self.default_model_type if model_type is None else model_type
        self.model_type = _check_choice(model_type, MODEL_TYPES, "model_type", name)
        self.rollout = _check_choice(rollout, ROLLOUTS, "rollout", name)
        kernels = [
            check_positive_int(k, f, name, odd=True)
            for k, f in (
                (spatio_kernel_enc, "spatio_kernel_enc"),
                (spatio_kernel_dec, "spatio_kernel_dec"),
            )
        ]
        self.downsampling = 2 ** (N_S // 2)
        self.channels_last = bool(channels_last)
        self.checkpoint = bool(checkpoint)
        self.core = SimVPCore(
            (self.frames, 2, self.height or 0, self.width or 0),
            hid_S=hid_S,
            hid_T=hid_T,
            N_S=N_S,
            N_T=N_T,
            model_type=self.model_type,
            mlp_ratio=float(mlp_ratio),
            drop=_check_rate(drop, "drop", name),
            drop_path=_check_rate(drop_path, "drop_path", name),
            spatio_kernel_enc=kernels[0],
            spatio_kernel_dec=kernels[1],
            channels_last=self.channels_last,
        )
        self.output = check_output(output, name)
        if self.output == "residual":
            nn.init.zeros_(self.readout.weight)
            nn.init.zeros_(self.readout.bias)

    @property
    def readout(self) -> nn.Conv2d:
        """The 1 x 1 output convolution (``core.dec.readout``), the output head's input."""
        return self.core.dec.readout

    def _call(self, window: Tensor, base: Tensor) -> Tensor:
        """``window (B, F, 2, H, W)`` and the latest frame ``base (B, 2, H, W)`` -> masses
        ``(B, F, 2, H, W)`` of the ``F`` frames after the window."""
        raw = self.core(window)
        return output_masses(raw, base.unsqueeze(1).expand_as(raw), self.output)

    def _freeze_stats(self, frozen: bool) -> None:
        for m in self.modules():
            if isinstance(m, _BatchNorm2d):
                m.frozen_stats = frozen

    def _predict(self, window: Tensor, base: Tensor) -> Tensor:
        if not (self.checkpoint and torch.is_grad_enabled()):
            return self._call(window, base)
        model = self

        class _Recompute:
            def __enter__(self):
                model._freeze_stats(True)

            def __exit__(self, *exc):
                model._freeze_stats(False)

        def contexts():
            return torch.utils.checkpoint.noop_context_fn()[0], _Recompute()

        return _checkpoint(self._call, window, base, use_reentrant=False, context_fn=contexts)

    def forward(
        self, masses: Tensor, mask: Tensor | None = None, *, extrap_start: int | None = None
    ) -> Prediction:
        """Predict ``masses (B, T, 2, H, W)``; ``mask`` is ignored.

        Returns:
            :class:`Prediction` with ``masses (B, T, 2, H, W)`` in the input's dtype.
        """
        name = type(self).__name__
        _, t_len, h, w = self.check_inputs(masses, mask, extrap_start)
        for field, want, got in (("height", self.height, h), ("width", self.width, w)):
            if want is not None and want != got:
                raise ValueError(
                    f"{name}: the grid must be height x width = {self.height} x {self.width}, "
                    f"got {h} x {w} ({field})"
                )
        dtype = compute_dtype(masses)
        fmt = torch.channels_last if self.channels_last else torch.contiguous_format
        frames = masses.to(dtype)
        n = self.frames
        vacuous = torch.zeros_like(frames[:, 0], memory_format=fmt)
        # seen[i]: what the network reads as frame i (the true frame before extrap_start, its
        # own output from there on); windows reach back before frame 0 with vacuous frames.
        seen: list[Tensor] = [frames[:, i] for i in range(t_len)]
        outputs: list[Tensor] = [vacuous]  # output 0: the estimate from no frames
        if extrap_start == 0:
            seen[0] = vacuous

        def window(end: int) -> Tensor:
            return torch.stack([seen[i] if i >= 0 else vacuous for i in range(end - n, end)], 1)

        first_fed = t_len if extrap_start is None else max(extrap_start, 1)
        for t in range(1, first_fed):  # teacher forcing: lead 0 of the window before t
            outputs.append(self._predict(window(t), seen[t - 1])[:, 0])
        t = first_fed
        while t < t_len:
            lead = self._predict(window(t), seen[t - 1])
            take = 1 if self.rollout == "step" else min(n, t_len - t)
            for j in range(take):
                outputs.append(lead[:, j])
                seen[t + j] = lead[:, j]
            t += take
        pred = torch.stack(outputs, dim=1).to(masses.dtype).contiguous()
        return Prediction(masses=pred)


class TAU(SimVP):
    """TAU (Temporal Attention Unit): :class:`SimVP` with ``model_type="tau"``, OpenSTL's TAU
    method without its differential divergence regularization (the project's loss instead)."""

    default_model_type = "tau"
