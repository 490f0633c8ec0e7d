"""PredRNN++ (Wang et al. 2018): Causal LSTM cells, a Gradient Highway Unit, zig-zag memory.

Baseline of the paper reduced to 3 layers (paper table: 1.8M parameters). Each layer ``k`` is a
Causal LSTM with temporal state ``(H^k, C^k)`` and the spatiotemporal memory ``M`` that zig-zags
through the stack: layer 1 at step ``t`` reads the memory written by the top layer at step
``t - 1``, layer ``k > 1`` the memory written by layer ``k - 1`` at step ``t``. A Gradient
Highway Unit (GHU) sits between layers 1 and 2: ``Z_t = GHU(H^1_t, Z_{t-1})`` is layer 2's input.
All tensors are ``(B, channels, H, W)`` on the grid of the input; every value is unitless.

Two variants (``variant=``), with ``X`` the layer input, ``*`` a ``k x k`` convolution (with
bias), ``sigma`` the logistic function and products elementwise:

``"released"`` (default): the equations of the authors' TensorFlow release
(``Yunbo426/predrnn-pp``, ``layers/CausalLSTMCell.py``; the OpenSTL port computes the same),
with one convolution per input tensor as there, so the parameter count is the release's:

* ``i = sigma(W_xi*X + W_hi*H_{t-1} + W_ci*C_{t-1})``, likewise ``f`` (``sigma``) and ``g``
  (``tanh``); ``C_t = f C_{t-1} + i g``
* ``i' = sigma(W_xi'*X + W_mi*M + W_c'i*C_t)``, ``f' = sigma(W_xf'*X + W_mf*M + W_c'f*C_t)``,
  ``g' = tanh(W_xg'*X + W_c'g*C_t)`` (``g'`` does not read ``M``);
  ``M_t = f' tanh(W_mm*M) + i' g'``
* ``o = tanh(W_xo*X + W_ho*H_{t-1} + W_co*C_t + W_mo*M_t)`` (reads ``H_{t-1}``);
  ``H_t = o tanh(W_1x1 [C_t, M_t])`` with a 1 x 1 convolution.

``"paper"``: the equations printed in the PredRNN++ paper (each bracket of gates from one
convolution over the concatenated inputs):

* ``[g, i, f] = [tanh, sigma, sigma](W1 * [X, H_{t-1}, C_{t-1}])``, ``C_t = f C_{t-1} + i g``
* ``[g', i', f'] = [tanh, sigma, sigma](W2 * [X, C_t, M])``,
  ``M_t = f' tanh(W3 * M) + i' g'``
* ``o = tanh(W4 * [X, C_t, M_t])``, ``H_t = o tanh(W5 * [C_t, M_t])`` (``W5`` ``k x k``).

GHU (same equations in both): ``P = tanh(W_px*X + W_pz*Z_{t-1})``,
``S = sigma(W_sx*X + W_sz*Z_{t-1})``, ``Z_t = S P + (1 - S) Z_{t-1}``; released: one convolution
of ``X`` and one of ``Z`` (as in ``layers/GradientHighwayUnit.py``), paper: one of ``[X, Z]``.

Not taken from the release: its tensor layer norm on every convolution output (``tln=True`` in
its training script; OpenSTL makes a per-element ``LayerNorm`` optional and its configs turn it
off) and its ``U(-0.001, 0.001)`` weight initialization; here weights keep PyTorch's default
initialization and forget-gate biases start at 1 (the release adds a constant 1).

The readout is a 1 x 1 convolution from the top hidden state to the two mass channels, then
:func:`~dpocc.models.base.valid_masses`. Parameters at 3 layers of 32 channels, 5 x 5 filters on
the full-resolution 2-channel grid: released 1,632,546 (paper table: 1.8M, -9.3%; the 1 x 1
``W_1x1`` is the difference), paper 1,778,594 (-1.2%). Time indexing and ``extrap_start``: see
:mod:`dpocc.models.recurrent`.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from dpocc.models.ops import Conv1x1
from dpocc.models.recurrent import RecurrentForecaster, check_positive_int, conv2d
from dpocc.models.variants import check_variant

__all__ = ["CausalLSTMCell", "GradientHighwayUnit", "PredRNNpp", "ReleasedCausalLSTMCell"]


class ReleasedCausalLSTMCell(nn.Module):
    """One Causal LSTM layer, released equations (see the module docstring).

    Args:
        in_channels: channels of the layer input ``X``.
        hidden: channels of ``H``, ``C`` and ``M``.
        kernel_size: filter size of every convolution but the 1 x 1 ``W_1x1``.
    """

    def __init__(self, in_channels: int, hidden: int, kernel_size: int) -> None:
        super().__init__()
        self.hidden = hidden
        self.input_conv = conv2d(in_channels, 7 * hidden, kernel_size)  # [i, f, g, i', f', g', o]
        self.hidden_conv = conv2d(hidden, 4 * hidden, kernel_size)  # H_{t-1}: [i, f, g, o]
        self.cell_conv = conv2d(hidden, 3 * hidden, kernel_size)  # C_{t-1}: [i, f, g]
        self.memory_conv = conv2d(hidden, 3 * hidden, kernel_size)  # M: [i', f', W_mm]
        self.new_cell_conv = conv2d(hidden, 4 * hidden, kernel_size)  # C_t: [i', f', g', o]
        self.new_memory_conv = conv2d(hidden, hidden, kernel_size)  # M_t: [o]
        self.cell_output = Conv1x1(2 * hidden, hidden)  # W_1x1
        with torch.no_grad():  # forget gates f, f' start at a total bias of 1 (released: + 1)
            for j in (1, 4):
                self.input_conv.bias[j * hidden : (j + 1) * hidden].fill_(1.0)
            for conv in (self.hidden_conv, self.cell_conv, self.memory_conv, self.new_cell_conv):
                conv.bias[hidden : 2 * hidden].zero_()

    def forward(self, x: Tensor, h: Tensor, c: Tensor, m: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """``x (B, C_in, H, W)``, ``h, c, m (B, hidden, H, W)`` -> new ``(h, c, m)``."""
        k = self.hidden
        x_i, x_f, x_g, x_i2, x_f2, x_g2, x_o = self.input_conv(x).split(k, dim=1)
        h_i, h_f, h_g, h_o = self.hidden_conv(h).split(k, dim=1)
        c_i, c_f, c_g = self.cell_conv(c).split(k, dim=1)
        i = torch.sigmoid(x_i + h_i + c_i)
        f = torch.sigmoid(x_f + h_f + c_f)
        c = torch.addcmul(f * c, i, torch.tanh(x_g + h_g + c_g))
        m_i, m_f, m_m = self.memory_conv(m).split(k, dim=1)
        n_i, n_f, n_g, n_o = self.new_cell_conv(c).split(k, dim=1)
        i = torch.sigmoid(x_i2 + m_i + n_i)
        f = torch.sigmoid(x_f2 + m_f + n_f)
        m = torch.addcmul(f * torch.tanh(m_m), i, torch.tanh(x_g2 + n_g))
        o = torch.tanh(x_o + h_o + n_o + self.new_memory_conv(m))
        h = o * torch.tanh(self.cell_output(torch.cat([c, m], dim=1)))
        return h, c, m


class CausalLSTMCell(nn.Module):
    """One Causal LSTM layer, the paper's printed equations (see the module docstring).

    Args:
        in_channels: channels of the layer input ``X``.
        hidden: channels of ``H``, ``C`` and ``M``.
        kernel_size: filter size of every convolution.
    """

    def __init__(self, in_channels: int, hidden: int, kernel_size: int) -> None:
        super().__init__()
        self.hidden = hidden
        self.temporal = conv2d(in_channels + 2 * hidden, 3 * hidden, kernel_size)  # [i, f, g]
        self.spatial = conv2d(in_channels + 2 * hidden, 3 * hidden, kernel_size)  # [i', f', g']
        self.memory = conv2d(hidden, hidden, kernel_size)  # W3
        self.output_gate = conv2d(in_channels + 2 * hidden, hidden, kernel_size)  # W4
        self.cell_output = conv2d(2 * hidden, hidden, kernel_size)  # W5
        with torch.no_grad():
            for conv in (self.temporal, self.spatial):
                conv.bias[hidden : 2 * hidden].fill_(1.0)

    def forward(self, x: Tensor, h: Tensor, c: Tensor, m: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """``x (B, C_in, H, W)``, ``h, c, m (B, hidden, H, W)`` -> new ``(h, c, m)``."""
        k = self.hidden
        z_if, z_g = self.temporal(torch.cat([x, h, c], dim=1)).split([2 * k, k], dim=1)
        i, f = torch.sigmoid(z_if).split(k, dim=1)
        c = torch.addcmul(f * c, i, torch.tanh(z_g))
        z_if, z_g = self.spatial(torch.cat([x, c, m], dim=1)).split([2 * k, k], dim=1)
        i, f = torch.sigmoid(z_if).split(k, dim=1)
        m = torch.addcmul(f * torch.tanh(self.memory(m)), i, torch.tanh(z_g))
        o = torch.tanh(self.output_gate(torch.cat([x, c, m], dim=1)))
        h = o * torch.tanh(self.cell_output(torch.cat([c, m], dim=1)))
        return h, c, m


class GradientHighwayUnit(nn.Module):
    """GHU: ``Z_t = S P + (1 - S) Z_{t-1}``, ``P = tanh(.)``, ``S = sigma(.)`` of ``X`` and ``Z``.

    Args:
        in_channels: channels of ``X``.
        hidden: channels of ``Z``.
        kernel_size: filter size.
        split: one convolution of ``X`` and one of ``Z`` (each with bias, as released) instead of
            one convolution of ``[X, Z]``; the same function with ``2 * hidden`` more biases.
    """

    def __init__(
        self, in_channels: int, hidden: int, kernel_size: int, split: bool = False
    ) -> None:
        super().__init__()
        self.hidden = hidden
        self.split = bool(split)
        if self.split:
            self.input_conv = conv2d(in_channels, 2 * hidden, kernel_size)  # X: [P, S]
            self.state_conv = conv2d(hidden, 2 * hidden, kernel_size)  # Z: [P, S]
        else:
            self.conv = conv2d(in_channels + hidden, 2 * hidden, kernel_size)  # [P, S]

    def forward(self, x: Tensor, z: Tensor) -> Tensor:
        """``x (B, C_in, H, W)``, ``z (B, hidden, H, W)`` -> new ``z``."""
        if self.split:
            gates = self.input_conv(x) + self.state_conv(z)
        else:
            gates = self.conv(torch.cat([x, z], dim=1))
        z_p, z_s = gates.split(self.hidden, dim=1)
        return torch.lerp(z, torch.tanh(z_p).to(z.dtype), torch.sigmoid(z_s).to(z.dtype))


class PredRNNpp(RecurrentForecaster):
    """PredRNN++ forecaster.

    Args:
        n_layers: number of Causal LSTM layers (paper baseline: 3); the GHU sits between layers
            1 and 2 when there are at least 2.
        hidden_channels: channels of every layer's states (32).
        kernel_size: filter size (5).
        variant: ``"released"`` (the authors' released equations, default) or ``"paper"`` (the
            printed ones); see the module docstring.
        channels_last: NHWC convolutions (faster on CPU; same result).
        checkpoint: recompute each step in the backward pass (less memory).
        output: the output head, ``"residual"`` (default) or ``"paper"``
            (:class:`~dpocc.models.recurrent.RecurrentForecaster`).

    ``forward(masses (B, T, 2, H, W), mask=None, *, extrap_start=None) -> Prediction``.
    """

    def __init__(
        self,
        n_layers: int = 3,
        hidden_channels: int = 32,
        kernel_size: int = 5,
        variant: str = "released",
        channels_last: bool = True,
        checkpoint: bool = False,
        output: str = "residual",
    ) -> None:
        super().__init__()
        name = type(self).__name__
        self.n_layers = check_positive_int(n_layers, "n_layers", name)
        self.hidden = check_positive_int(hidden_channels, "hidden_channels", name)
        self.kernel_size = check_positive_int(kernel_size, "kernel_size", name, odd=True)
        self.variant = check_variant(variant, name)
        self.channels_last = bool(channels_last)
        self.checkpoint = bool(checkpoint)
        nh, k = self.hidden, self.kernel_size
        released = self.variant == "released"
        cell = ReleasedCausalLSTMCell if released else CausalLSTMCell
        self.cells = nn.ModuleList(cell(2 if i == 0 else nh, nh, k) for i in range(self.n_layers))
        self.ghu = GradientHighwayUnit(nh, nh, k, split=released) if self.n_layers > 1 else None
        self.readout = Conv1x1(nh, 2)
        self.set_output(output)

    def initial_state(
        self, b: int, h: int, w: int, dtype: torch.dtype, device: torch.device
    ) -> tuple[Tensor, ...]:
        """``(H^1..H^n, C^1..C^n, M, Z)``; the cell states ``C`` are at least float32."""
        cell = torch.promote_types(dtype, torch.float32)
        n, nh = self.n_layers, self.hidden
        hs = [self.zeros(b, nh, h, w, dtype, device) for _ in range(n)]
        cs = [self.zeros(b, nh, h, w, cell, device) for _ in range(n)]
        return (
            *hs,
            *cs,
            self.zeros(b, nh, h, w, dtype, device),
            self.zeros(b, nh, h, w, dtype, device),
        )

    def step(self, frame: Tensor, *state: Tensor) -> tuple[Tensor, ...]:
        """``frame (B, 2, H, W)`` and ``(H.., C.., M, Z)`` -> ``(H^n, H.., C.., M, Z)``."""
        n = self.n_layers
        hs, cs = list(state[:n]), list(state[n : 2 * n])
        m, z = state[2 * n], state[2 * n + 1]
        dtype = hs[0].dtype
        x = frame
        for k, cell in enumerate(self.cells):
            h_new, cs[k], m = cell(x, hs[k], cs[k], m)
            hs[k] = h_new.to(dtype)
            m = m.to(dtype)
            x = hs[k]
            if k == 0 and self.ghu is not None:
                z = self.ghu(x, z)
                x = z
        return (hs[-1], *hs, *cs, m, z)
