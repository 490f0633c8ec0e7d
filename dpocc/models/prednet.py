"""PredNet (Lotter et al. 2016) with the semantics of the authors' Keras layer.

Per layer ``l`` (``l = 0`` the input layer, ``L`` layers in all) there are a recurrent unit
``R_l`` (a ConvLSTM with ``R_l`` channels), a prediction ``Ahat_l`` and a target ``A_l`` (``S_l``
channels each) and an error ``E_l`` (``2 * S_l`` channels); layer ``l`` works on an
``H / 2**l x W / 2**l`` grid. One time step ``t``:

1. Top-down, ``l = L-1 .. 0``: the ConvLSTM input is
   ``concat(R_l(t-1), E_l(t-1), upsample2x(R_{l+1}(t)))`` (the last part absent at the top);
   one convolution gives the four gate pre-activations ``[i, f, o, g]`` at once; ``i, f, o`` use
   Keras' ``hard_sigmoid(x) = clip(0.2 x + 0.5, 0, 1)``, ``g`` uses ``tanh``;
   ``C = f * C + i * g`` and ``R = o * tanh(C)``.
2. Bottom-up, ``l = 0 .. L-1``: ``Ahat_l = relu(conv(R_l))`` for ``l > 0``; at layer 0 the
   convolution's two channels go through the output head (``output``, see below);
   ``E_l = concat(relu(Ahat_l - A_l), relu(A_l - Ahat_l))``;
   ``A_{l+1} = maxpool2(relu(conv(E_l)))``, with ``A_0`` the input frame.

Output head. ``output="residual"`` (default): ``Ahat_0`` is
:func:`~dpocc.models.base.residual_masses` of the layer-0 convolution over the latest frame the
network has: the true frame ``t - 1`` or, when extrapolating, its own output ``t - 1``; that
convolution starts at zero, so the untrained network predicts persistence.
``output="paper"``: :func:`~dpocc.models.base.valid_masses` of the convolution (relu, clip at 1
as Keras' ``pixel_max``, then the division that keeps ``m(O) + m(F) <= 1``), the authors'
formulation, whose gradient vanishes once every output is negative (docs/models.md).

Every convolution is ``k x k`` (3 by default), "same" padding, with bias; all states start at 0.
These semantics and their sources: docs/decisions.md, "PredNet semantics".

Time indexing. ``Ahat_0`` of step ``t`` is computed before step ``t``'s frame is seen, from the
states of step ``t - 1``, so it is the estimate of frame ``t`` from frames ``< t``: output index
``t`` of :class:`~dpocc.models.base.Prediction` is exactly Keras' output of step ``t``. Index 0
comes from the zero initial states.

Extrapolation (Keras' ``extrap_start_time``). From step ``s = extrap_start`` on, the frame
prediction of the previous step replaces the input frame: the target ``A_0`` of step ``t >= s``
is output ``t - 1`` (at ``t = s = 0``, where there is no previous prediction, the zero tensor,
Keras' initial state). Output ``t > s`` therefore depends on the frames ``< s`` and on outputs
``s - 1 .. t - 2``, never on a ground-truth frame at or after ``s``. The error units of those
steps measure the change between consecutive predictions, not an error against data.

Dilation. ``dilation[l]`` applies to every convolution that reads maps on layer ``l``'s grid:
layer ``l``'s gate convolution, its prediction (``Ahat_l``) convolution and, for ``l < L - 1``,
the target convolution ``E_l -> A_{l+1}`` (which runs on layer ``l``'s grid before the
max-pooling). Padding is ``dilation * (k // 2)``, so every map keeps its size. The dynamic prong's
"2-dilated convolution in its second layer" [paper] is ``dilation=(1, 2)``: its layer-1 gate and
prediction convolutions are dilated, the layer-0 target convolution is not.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from dpocc.models.base import Forecaster, Prediction, check_output, compute_dtype, output_masses

__all__ = ["PredNet", "hard_sigmoid", "normalize_layer_ints"]


def hard_sigmoid(x: Tensor) -> Tensor:
    """Keras' ``hard_sigmoid``: ``clip(0.2 x + 0.5, 0, 1)`` (not torch's slope-1/6 version)."""
    return torch.clamp(x * 0.2 + 0.5, 0.0, 1.0)


def normalize_layer_ints(
    value: int | Sequence[int], n_layers: int, field: str, owner: str, minimum: int = 1
) -> tuple[int, ...]:
    """Broadcast an int or check a per-layer sequence of ints; raise naming ``field``."""
    if isinstance(value, bool):
        raise TypeError(f"{owner}: {field} must be an int or a sequence of ints, got {value!r}")
    if isinstance(value, int):
        value = (value,) * n_layers
    try:
        out = tuple(value)
    except TypeError:
        raise TypeError(
            f"{owner}: {field} must be an int or a sequence of ints, got {value!r}"
        ) from None
    if len(out) != n_layers:
        raise ValueError(f"{owner}: {field} needs {n_layers} entries (one per layer), got {out}")
    for v in out:
        if isinstance(v, bool) or not isinstance(v, int) or v < minimum:
            raise ValueError(f"{owner}: {field} entries must be ints >= {minimum}, got {out}")
    return out


class PredNet(Forecaster):
    """PredNet with fused gate convolutions.

    Args:
        stack_sizes: channels ``S_l`` of targets and predictions per layer; ``S_0`` must be 2
            (m(O), m(F)). The number of entries is the number of layers ``L``.
        r_stack_sizes: channels ``R_l`` of the ConvLSTM of each layer; None: equal to
            ``stack_sizes``.
        dilation: per-layer dilation (an int applies to every layer); see the module docstring
            for the convolutions it applies to.
        kernel_size: odd filter size of every convolution (3 in the released code).
        channels_last: run the convolutions on channels-last (NHWC) tensors, the faster layout
            for oneDNN on CPU and for cuDNN under mixed precision. The result does not depend on it.
        return_errors: return the per-layer error units in :attr:`Prediction.errors`.
        checkpoint: recompute each time step in the backward pass instead of storing its
            activations (less memory, about one more forward pass of compute).
        output: the output head, ``"residual"`` or ``"paper"`` (module docstring).

    ``forward(masses, mask=None, *, extrap_start=None)`` takes ``masses (B, T, 2, H, W)`` with
    ``H`` and ``W`` divisible by ``2**(L - 1)``; ``mask`` is ignored. It returns
    :class:`~dpocc.models.base.Prediction` with ``masses`` (in the input's dtype) and ``errors``.

    Under autocast the convolutions, hidden states and error units run in the autocast dtype;
    the LSTM cell states stay in float32.
    """

    needs_mask = False
    has_dynamic_output = False

    def __init__(
        self,
        stack_sizes: Sequence[int] = (2, 48, 96),
        r_stack_sizes: Sequence[int] | None = None,
        dilation: int | Sequence[int] = 1,
        kernel_size: int = 3,
        channels_last: bool = True,
        return_errors: bool = True,
        checkpoint: bool = False,
        output: str = "residual",
    ) -> None:
        super().__init__()
        name = type(self).__name__
        self.output = check_output(output, name)
        stack = tuple(stack_sizes)
        n = len(stack)
        if n < 1:
            raise ValueError(f"{name}: stack_sizes needs at least one layer, got {stack}")
        stack = normalize_layer_ints(stack, n, "stack_sizes", name)
        if stack[0] != 2:
            raise ValueError(
                f"{name}: stack_sizes[0] must be 2 (the m(O), m(F) channels), got {stack[0]}"
            )
        r_stack = normalize_layer_ints(
            stack if r_stack_sizes is None else r_stack_sizes, n, "r_stack_sizes", name
        )
        dil = normalize_layer_ints(dilation, n, "dilation", name)
        if isinstance(kernel_size, bool) or not isinstance(kernel_size, int):
            raise TypeError(f"{name}: kernel_size must be an odd int, got {kernel_size!r}")
        if kernel_size < 1 or kernel_size % 2 == 0:
            raise ValueError(f"{name}: kernel_size must be an odd int >= 1, got {kernel_size}")

        self.stack_sizes = stack
        self.r_stack_sizes = r_stack
        self.dilation = dil
        self.kernel_size = kernel_size
        self.n_layers = n
        self.downsampling = 2 ** (n - 1)
        self.channels_last = bool(channels_last)
        self.return_errors = bool(return_errors)
        self.checkpoint = bool(checkpoint)

        def conv(c_in: int, c_out: int, d: int) -> nn.Conv2d:
            return nn.Conv2d(
                c_in, c_out, kernel_size, padding=d * (kernel_size // 2), dilation=d, bias=True
            )

        self.gates = nn.ModuleList()
        self.ahat = nn.ModuleList()
        self.target = nn.ModuleList()
        for layer in range(n):
            c_in = 2 * stack[layer] + r_stack[layer] + (r_stack[layer + 1] if layer < n - 1 else 0)
            # Output channels [i, f, o, g], R_l each.
            self.gates.append(conv(c_in, 4 * r_stack[layer], dil[layer]))
            self.ahat.append(conv(r_stack[layer], stack[layer], dil[layer]))
            if layer < n - 1:
                self.target.append(conv(2 * stack[layer], stack[layer + 1], dil[layer]))
        if self.output == "residual":
            nn.init.zeros_(self.ahat[0].weight)
            nn.init.zeros_(self.ahat[0].bias)

    # ---------------------------------------------------------------------------------------
    def _zero_states(
        self, b: int, h: int, w: int, dtype: torch.dtype, device: torch.device
    ) -> tuple[list[Tensor], list[Tensor], list[Tensor]]:
        cell_dtype = torch.promote_types(dtype, torch.float32)
        fmt = torch.channels_last if self.channels_last else torch.contiguous_format
        r, c, e = [], [], []
        for layer in range(self.n_layers):
            hl, wl = h >> layer, w >> layer
            for states, ch, dt in (
                (r, self.r_stack_sizes[layer], dtype),
                (c, self.r_stack_sizes[layer], cell_dtype),
                (e, 2 * self.stack_sizes[layer], dtype),
            ):
                zero = torch.empty(b, ch, hl, wl, dtype=dt, device=device, memory_format=fmt)
                states.append(zero.zero_())
        return r, c, e

    def _step(self, a: Tensor, base: Tensor, *state: Tensor) -> tuple[Tensor, ...]:
        """One time step. ``a`` is the target frame, ``base`` the latest frame estimate before
        it (the residual head's base), ``state`` is ``r_0..r_{L-1}, c_0.., e_0..``; returns
        ``(frame_prediction, r.., c.., e..)``."""
        n = self.n_layers
        r_prev, c_prev, e_prev = state[:n], state[n : 2 * n], state[2 * n :]
        dtype = r_prev[0].dtype
        r: list[Tensor] = [r_prev[0]] * n
        c: list[Tensor] = [c_prev[0]] * n
        up: Tensor | None = None
        for layer in reversed(range(n)):
            parts = [r_prev[layer], e_prev[layer]]
            if up is not None:
                parts.append(up)
            z = self.gates[layer](torch.cat(parts, dim=1))
            k = self.r_stack_sizes[layer]
            z_sig, z_g = z.split([3 * k, k], dim=1)
            i, f, o = hard_sigmoid(z_sig).split(k, dim=1)
            g = torch.tanh(z_g)
            c[layer] = torch.addcmul(f * c_prev[layer], i, g)
            r[layer] = (o * torch.tanh(c[layer])).to(dtype)
            if layer > 0:
                up = F.interpolate(r[layer], scale_factor=2.0, mode="nearest")
        e: list[Tensor] = []
        frame = a
        for layer in range(n):
            ahat = self.ahat[layer](r[layer])
            if layer == 0:
                ahat = output_masses(ahat, base, self.output)
                frame = ahat
            else:
                ahat = F.relu(ahat)
            diff = ahat - a
            e.append(torch.cat([F.relu(diff), F.relu(-diff)], dim=1))
            if layer < n - 1:
                a = F.max_pool2d(F.relu(self.target[layer](e[layer])), 2)
        return (frame, *r, *c, *e)

    def forward(
        self, masses: Tensor, mask: Tensor | None = None, *, extrap_start: int | None = None
    ) -> Prediction:
        """Run the network over ``masses (B, T, 2, H, W)``; see the class docstring."""
        b, t_len, h, w = self.check_inputs(masses, mask, extrap_start)
        dtype = compute_dtype(masses)
        fmt = torch.channels_last if self.channels_last else torch.contiguous_format
        frames = masses.to(dtype)
        r, c, e = self._zero_states(b, h, w, dtype, masses.device)
        state: tuple[Tensor, ...] = (*r, *c, *e)
        n = self.n_layers
        previous = torch.zeros_like(frames[:, 0], memory_format=fmt)
        latest = previous  # the latest estimate of frame t - 1: the residual head's base
        predictions: list[Tensor] = []
        errors: list[list[Tensor]] = [[] for _ in range(n)]
        for t in range(t_len):
            extrapolating = extrap_start is not None and t >= extrap_start
            a = previous if extrapolating else frames[:, t].contiguous(memory_format=fmt)
            out = self.run_step(self._step, self.checkpoint, a, latest, *state)
            previous, state = out[0], out[1:]
            latest = previous if extrapolating else a
            predictions.append(previous)
            if self.return_errors:
                for layer in range(n):
                    errors[layer].append(state[2 * n + layer])
        pred = torch.stack(predictions, dim=1).to(masses.dtype).contiguous()
        errs = (
            [torch.stack(el, dim=1).contiguous() for el in errors] if self.return_errors else None
        )
        return Prediction(masses=pred, errors=errs)
