"""PredRNN++ (Wang et al. 2018): Causal LSTM cells, a Gradient Highway Unit, zig-zag memory.

Baseline of the paper reduced to 3 layers (SPEC section 5, paper table: 1.8M parameters). Each
layer ``k`` is a Causal LSTM with temporal state ``(H^k, C^k)`` and the spatiotemporal memory
``M`` that zig-zags through the stack: layer 1 at step ``t`` reads the memory written by the top
layer at step ``t - 1``, layer ``k > 1`` the memory written by layer ``k - 1`` at step ``t``. A
Gradient Highway Unit (GHU) sits between layers 1 and 2: ``Z_t = GHU(H^1_t, Z_{t-1})`` is layer
2's input.

Causal LSTM, with ``X`` the layer input and ``*`` a ``k x k`` convolution (the paper's equations;
each bracket of gates comes from one convolution over the concatenated inputs):

* ``[g, i, f] = [tanh, sigma, sigma](W1 * [X, H_{t-1}, C_{t-1}])``, ``C_t = f C_{t-1} + i g``
* ``[g', i', f'] = [tanh, sigma, sigma](W2 * [X, C_t, M^{k-1}])``,
  ``M_t = f' tanh(W3 * M^{k-1}) + i' g'``
* ``o = tanh(W4 * [X, C_t, M_t])``, ``H_t = o tanh(W5 * [C_t, M_t])``

GHU: ``P = tanh(W_p * [X, Z_{t-1}])``, ``S = sigma(W_s * [X, Z_{t-1}])``,
``Z_t = S P + (1 - S) Z_{t-1}``.

The readout is a 1 x 1 convolution from the top hidden state to the two mass channels, then
:func:`~dpocc.models.base.valid_masses`. With 3 layers of 32 channels and 5 x 5 filters on the
full-resolution 2-channel grid there are 1,778,594 parameters (paper: 1.8M). Forget-gate biases
start at 1. Time indexing and ``extrap_start``: see :mod:`dpocc.models.recurrent`.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from dpocc.models.recurrent import RecurrentForecaster, check_positive_int, conv2d

__all__ = ["CausalLSTMCell", "GradientHighwayUnit", "PredRNNpp"]


class CausalLSTMCell(nn.Module):
    """One Causal LSTM layer.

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
    """GHU: ``Z_t = S P + (1 - S) Z_{t-1}`` with ``[P, S]`` from one convolution of ``[X, Z]``."""

    def __init__(self, in_channels: int, hidden: int, kernel_size: int) -> None:
        super().__init__()
        self.hidden = hidden
        self.conv = conv2d(in_channels + hidden, 2 * hidden, kernel_size)  # [P, S]

    def forward(self, x: Tensor, z: Tensor) -> Tensor:
        """``x (B, C_in, H, W)``, ``z (B, hidden, H, W)`` -> new ``z``."""
        z_p, z_s = self.conv(torch.cat([x, z], dim=1)).split(self.hidden, dim=1)
        return torch.lerp(z, torch.tanh(z_p).to(z.dtype), torch.sigmoid(z_s).to(z.dtype))


class PredRNNpp(RecurrentForecaster):
    """PredRNN++ forecaster.

    Args:
        n_layers: number of Causal LSTM layers (paper baseline: 3); the GHU sits between layers
            1 and 2 when there are at least 2.
        hidden_channels: channels of every layer's states (32).
        kernel_size: filter size (5).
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
        channels_last: bool = True,
        checkpoint: bool = False,
        output: str = "residual",
    ) -> None:
        super().__init__()
        name = type(self).__name__
        self.n_layers = check_positive_int(n_layers, "n_layers", name)
        self.hidden = check_positive_int(hidden_channels, "hidden_channels", name)
        self.kernel_size = check_positive_int(kernel_size, "kernel_size", name, odd=True)
        self.channels_last = bool(channels_last)
        self.checkpoint = bool(checkpoint)
        nh, k = self.hidden, self.kernel_size
        self.cells = nn.ModuleList(
            CausalLSTMCell(2 if i == 0 else nh, nh, k) for i in range(self.n_layers)
        )
        self.ghu = GradientHighwayUnit(nh, nh, k) if self.n_layers > 1 else None
        self.readout = nn.Conv2d(nh, 2, 1)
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
