"""MIM, Memory In Memory (Wang et al. 2019), reduced to 3 layers (SPEC section 5: 6.8M).

Layer 1 is a spatiotemporal LSTM (PredRNN's ST-LSTM); every higher layer is a MIM block, whose
forget gate is replaced by two cascaded recurrent modules: the non-stationary module MIM-N over
the difference of the lower layer's hidden states ``H^{l-1}_t - H^{l-1}_{t-1}`` and the
stationary module MIM-S over MIM-N's output. The spatiotemporal memory ``M`` zig-zags as in
PredRNN: layer 1 at step ``t`` reads the top layer's memory of step ``t - 1``.

Equations (``*`` a ``k x k`` convolution, ``o`` the Hadamard product with a per-pixel weight;
each bracket of gates comes from one convolution of the concatenated inputs):

ST-LSTM (layer 1, input ``X``):
  ``[i, f, o_x, g] = W1 * [X, H_{t-1}]``; ``C_t = sigma(f) C_{t-1} + sigma(i) tanh(g)``;
  ``[i', f', g'] = W2 * [X, M]``; ``M_t = sigma(f') M + sigma(i') tanh(g')``;
  ``o = sigma(o_x + W3 * [C_t, M_t])``; ``H_t = o tanh(W_1x1 * [C_t, M_t])``.

MIM block (layer ``l``, input ``X = H^{l-1}_t``):
  ``[i, o_x, g] = W1 * [X, H^l_{t-1}]``;
  ``D_t = MIM-N(X - H^{l-1}_{t-1}; N_{t-1})``; ``T_t = MIM-S(D_t, C^l_{t-1}; S_{t-1})``;
  ``C^l_t = T_t + sigma(i) tanh(g)``;
  ``[i', f', g'] = W2 * [X, M^{l-1}_t]``; ``M^l_t = sigma(f') M^{l-1}_t + sigma(i') tanh(g')``;
  ``o = sigma(o_x + W3 * [C_t, M_t])``; ``H^l_t = o tanh(W_1x1 * [C_t, M_t])``.

MIM-N and MIM-S are peephole ConvLSTMs with per-pixel peephole weights ``w (hidden, H, W)``, as
in the authors' release (SPEC section 5: these weights, ``12 * hidden * H * W`` in all, dominate
the parameter count). For input ``u``, convolution input ``v`` and state ``Q``:
  ``[i, f, o, g] = W * [u, v]``; ``i = sigma(i + w_i o Q_{t-1})``; ``f = sigma(f + w_f o Q_{t-1})``;
  ``Q_t = f Q_{t-1} + i tanh(g)``; ``o = sigma(o + w_o o Q_t)``; output ``o tanh(Q_t)``.
  MIM-N: ``u = H^{l-1}_t - H^{l-1}_{t-1}``, ``v = Q = N``. MIM-S: ``u = D_t``,
  ``v = C^l_{t-1}``, ``Q = S``.

Every state, the module states ``N`` and ``S`` included, is zero at the start of every
:meth:`forward` call (a pitfall of public ports that keep ``S`` across batches), and the hidden
state difference of the first step is taken against the zero initial state. Peephole weights
start at 0, forget-gate biases at 1. The per-pixel weights fix the grid size: ``height`` and
``width`` must match the input. With 3 layers of 32 channels, 3 x 3 filters and a 128 x 128 grid
there are 6,938,914 parameters (paper: 6.8M).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from dpocc.models.base import Prediction
from dpocc.models.recurrent import RecurrentForecaster, check_positive_int, conv2d

__all__ = ["MIM", "MIMBlock", "PeepholeModule", "SpatioTemporalLSTMCell"]


class SpatioTemporalLSTMCell(nn.Module):
    """PredRNN's ST-LSTM, MIM's first layer."""

    def __init__(self, in_channels: int, hidden: int, kernel_size: int) -> None:
        super().__init__()
        self.hidden = hidden
        self.temporal = conv2d(in_channels + hidden, 4 * hidden, kernel_size)  # [i, f, o, g]
        self.spatial = conv2d(in_channels + hidden, 3 * hidden, kernel_size)  # [i', f', g']
        self.output_gate = conv2d(2 * hidden, hidden, kernel_size)
        self.cell_output = nn.Conv2d(2 * hidden, hidden, 1)
        with torch.no_grad():
            self.temporal.bias[hidden : 2 * hidden].fill_(1.0)
            self.spatial.bias[hidden : 2 * hidden].fill_(1.0)

    def forward(self, x: Tensor, h: Tensor, c: Tensor, m: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """``x (B, C_in, H, W)``, ``h, c, m (B, hidden, H, W)`` -> new ``(h, c, m)``."""
        k = self.hidden
        z_if, z_o, z_g = self.temporal(torch.cat([x, h], dim=1)).split([2 * k, k, k], dim=1)
        i, f = torch.sigmoid(z_if).split(k, dim=1)
        c = torch.addcmul(f * c, i, torch.tanh(z_g))
        z_if, z_g = self.spatial(torch.cat([x, m], dim=1)).split([2 * k, k], dim=1)
        i, f = torch.sigmoid(z_if).split(k, dim=1)
        m = torch.addcmul(f * m, i, torch.tanh(z_g))
        cm = torch.cat([c.to(m.dtype), m], dim=1)
        o = torch.sigmoid(z_o + self.output_gate(cm))
        h = o * torch.tanh(self.cell_output(cm))
        return h, c, m


class PeepholeModule(nn.Module):
    """MIM-N / MIM-S: a ConvLSTM with per-pixel peephole weights (see the module docstring).

    Args:
        in_channels: channels of the input ``u``.
        hidden: channels of ``v`` and of the state ``Q``.
        kernel_size: filter size.
        height, width: grid size of the per-pixel weights.
    """

    def __init__(
        self, in_channels: int, hidden: int, kernel_size: int, height: int, width: int
    ) -> None:
        super().__init__()
        self.hidden = hidden
        self.conv = conv2d(in_channels + hidden, 4 * hidden, kernel_size)  # [i, f, o, g]
        self.peep_i = nn.Parameter(torch.zeros(hidden, height, width))
        self.peep_f = nn.Parameter(torch.zeros(hidden, height, width))
        self.peep_o = nn.Parameter(torch.zeros(hidden, height, width))
        with torch.no_grad():
            self.conv.bias[hidden : 2 * hidden].fill_(1.0)

    def forward(self, u: Tensor, v: Tensor, q: Tensor) -> tuple[Tensor, Tensor]:
        """``u (B, C_in, H, W)``, ``v, q (B, hidden, H, W)`` -> ``(output, new q)``."""
        z_i, z_f, z_o, z_g = self.conv(torch.cat([u, v.to(u.dtype)], dim=1)).split(
            self.hidden, dim=1
        )
        i = torch.sigmoid(torch.addcmul(z_i, self.peep_i, q))
        f = torch.sigmoid(torch.addcmul(z_f, self.peep_f, q))
        q = torch.addcmul(f * q, i, torch.tanh(z_g))
        o = torch.sigmoid(torch.addcmul(z_o, self.peep_o, q))
        return o * torch.tanh(q), q


class MIMBlock(nn.Module):
    """A MIM block: ST-LSTM whose forget gate is the MIM-N -> MIM-S cascade."""

    def __init__(
        self, in_channels: int, hidden: int, kernel_size: int, height: int, width: int
    ) -> None:
        super().__init__()
        self.hidden = hidden
        self.temporal = conv2d(in_channels + hidden, 3 * hidden, kernel_size)  # [i, o, g]
        self.spatial = conv2d(in_channels + hidden, 3 * hidden, kernel_size)  # [i', f', g']
        self.non_stationary = PeepholeModule(in_channels, hidden, kernel_size, height, width)
        self.stationary = PeepholeModule(hidden, hidden, kernel_size, height, width)
        self.output_gate = conv2d(2 * hidden, hidden, kernel_size)
        self.cell_output = nn.Conv2d(2 * hidden, hidden, 1)
        with torch.no_grad():
            self.spatial.bias[hidden : 2 * hidden].fill_(1.0)

    def forward(
        self,
        x: Tensor,
        x_prev: Tensor,
        h: Tensor,
        c: Tensor,
        m: Tensor,
        n: Tensor,
        s: Tensor,
    ) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
        """Inputs ``H^{l-1}_t, H^{l-1}_{t-1}, H^l_{t-1}, C^l_{t-1}, M^{l-1}_t, N_{t-1},
        S_{t-1}`` (all ``(B, hidden, H, W)``) -> new ``(h, c, m, n, s)``."""
        k = self.hidden
        z_i, z_o, z_g = self.temporal(torch.cat([x, h], dim=1)).split(k, dim=1)
        d, n = self.non_stationary(x - x_prev, n, n)
        t_out, s = self.stationary(d, c, s)
        c = torch.addcmul(t_out, torch.sigmoid(z_i), torch.tanh(z_g))
        z_if, z_g = self.spatial(torch.cat([x, m], dim=1)).split([2 * k, k], dim=1)
        i, f = torch.sigmoid(z_if).split(k, dim=1)
        m = torch.addcmul(f * m, i, torch.tanh(z_g))
        cm = torch.cat([c.to(m.dtype), m], dim=1)
        o = torch.sigmoid(z_o + self.output_gate(cm))
        h = o * torch.tanh(self.cell_output(cm))
        return h, c, m, n, s


class MIM(RecurrentForecaster):
    """MIM forecaster.

    Args:
        height, width: grid size in cells (fixed by the per-pixel peephole weights; SPEC
            section 1: 128 x 128).
        n_layers: layers (paper baseline: 3): one ST-LSTM, then MIM blocks.
        hidden_channels: channels of every state (32).
        kernel_size: filter size (3).
        channels_last: NHWC convolutions (same result).
        checkpoint: recompute each step in the backward pass (much less memory).
        output: the output head, ``"residual"`` (default) or ``"paper"``
            (:class:`~dpocc.models.recurrent.RecurrentForecaster`).

    ``forward(masses (B, T, 2, height, width), mask=None, *, extrap_start=None) -> Prediction``.
    """

    def __init__(
        self,
        height: int = 128,
        width: int = 128,
        n_layers: int = 3,
        hidden_channels: int = 32,
        kernel_size: int = 3,
        channels_last: bool = True,
        checkpoint: bool = False,
        output: str = "residual",
    ) -> None:
        super().__init__()
        name = type(self).__name__
        self.height = check_positive_int(height, "height", name)
        self.width = check_positive_int(width, "width", name)
        self.n_layers = check_positive_int(n_layers, "n_layers", name)
        self.hidden = check_positive_int(hidden_channels, "hidden_channels", name)
        self.kernel_size = check_positive_int(kernel_size, "kernel_size", name, odd=True)
        self.channels_last = bool(channels_last)
        self.checkpoint = bool(checkpoint)
        nh, k = self.hidden, self.kernel_size
        self.first = SpatioTemporalLSTMCell(2, nh, k)
        self.blocks = nn.ModuleList(
            MIMBlock(nh, nh, k, self.height, self.width) for _ in range(self.n_layers - 1)
        )
        self.readout = nn.Conv2d(nh, 2, 1)
        self.set_output(output)

    def forward(
        self, masses: Tensor, mask: Tensor | None = None, *, extrap_start: int | None = None
    ) -> Prediction:
        """See :class:`MIM`; the grid must be ``height x width``."""
        if masses.ndim == 5 and tuple(masses.shape[-2:]) != (self.height, self.width):
            raise ValueError(
                f"MIM: the grid must be height x width = {self.height} x {self.width} (the size "
                f"of the per-pixel peephole weights), got {masses.shape[-2]} x {masses.shape[-1]}"
            )
        return super().forward(masses, mask, extrap_start=extrap_start)

    def initial_state(
        self, b: int, h: int, w: int, dtype: torch.dtype, device: torch.device
    ) -> tuple[Tensor, ...]:
        """``(H^1..H^L, C^1..C^L, M, N^2..N^L, S^2..S^L)``, zeros; cell states at least fp32."""
        cell = torch.promote_types(dtype, torch.float32)
        n, nh = self.n_layers, self.hidden
        hs = [self.zeros(b, nh, h, w, dtype, device) for _ in range(n)]
        cs = [self.zeros(b, nh, h, w, cell, device) for _ in range(n)]
        m = self.zeros(b, nh, h, w, dtype, device)
        ns = [self.zeros(b, nh, h, w, cell, device) for _ in range(n - 1)]
        ss = [self.zeros(b, nh, h, w, cell, device) for _ in range(n - 1)]
        return (*hs, *cs, m, *ns, *ss)

    def step(self, frame: Tensor, *state: Tensor) -> tuple[Tensor, ...]:
        """``frame (B, 2, H, W)`` and the states -> ``(H^L, *new states)``."""
        n = self.n_layers
        hs, cs = list(state[:n]), list(state[n : 2 * n])
        m = state[2 * n]
        ns = list(state[2 * n + 1 : 3 * n])
        ss = list(state[3 * n :])
        dtype = hs[0].dtype
        h_new, cs[0], m = self.first(frame, hs[0], cs[0], m)
        new_hs = [h_new.to(dtype)]
        m = m.to(dtype)
        for j, block in enumerate(self.blocks, start=1):
            h_new, cs[j], m, ns[j - 1], ss[j - 1] = block(
                new_hs[j - 1], hs[j - 1], hs[j], cs[j], m, ns[j - 1], ss[j - 1]
            )
            new_hs.append(h_new.to(dtype))
            m = m.to(dtype)
        return (new_hs[-1], *new_hs, *cs, m, *ns, *ss)
