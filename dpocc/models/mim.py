"""MIM, Memory In Memory (Wang et al. 2019), reduced to 3 layers (paper table: 6.8M parameters).

Layer 1 is a spatiotemporal LSTM (ST-LSTM); every higher layer is a MIM block, whose forget gate
is replaced by two cascaded recurrent modules: the non-stationary module MIM-N, which reads
differences of hidden states, and the stationary module MIM-S over MIM-N's output ``D``. The
spatiotemporal memory ``M`` zig-zags as in PredRNN: layer 1 at step ``t`` reads the top layer's
memory of step ``t - 1``. All tensors are ``(B, channels, H, W)``; every value is unitless.

Notation: ``*`` a ``k x k`` convolution with bias (``W_1x1`` a 1 x 1 one), ``o`` the Hadamard
product with a per-pixel weight ``w (hidden, H, W)``, other products elementwise.

Two variants (``variant=``):

``"released"`` (default): the equations of the authors' TensorFlow release (``Yunbo426/MIM``:
``src/layers/SpatioTemporalLSTMCellv2.py``, ``MIMBlock.py``, ``MIMN.py``, ``src/models/mim.py``),
with one convolution per input tensor as there, so the parameter count is the release's.

  ST-LSTM (layer 1, input ``X``): ``[x_i, x_g, x_f, x_o] = W_x*X``, ``[h_i, h_g, h_f, h_o] =
  W_h*H_{t-1}``, ``[m_i, m_g, m_f, m_o] = W_m*M``; the x-weights are shared by the temporal and
  the spatial gates: ``C_t = sigma(x_f + h_f) C_{t-1} + sigma(x_i + h_i) tanh(x_g + h_g)``,
  ``M_t = sigma(x_f + m_f) M + sigma(x_i + m_i) tanh(x_g + m_g)``,
  ``o = sigma(x_o + h_o + m_o)`` (reads the incoming ``M``), ``H_t = o tanh(W_1x1*[C_t, M_t])``.

  MIM block (layer ``l``, input ``X = H^{l-1}_t``, incoming memory ``M = M^{l-1}_t``):
  ``[x_i, x_g, x_f, x_o] = W_x*X``, ``[h_i, h_g, h_o] = W_h*H^l_{t-1}``,
  ``[m_i, m_g, m_f, m_o] = W_m*M``; ``M^l_t = sigma(x_f + m_f) M + sigma(x_i + m_i)
  tanh(x_g + m_g)``; ``(D^l_t, N^l_t) = MIM-N(u^l_t, D^l_{t-1}; N^l_{t-1})``;
  ``(T_t, S^l_t) = MIM-S(D^l_t, C^l_{t-1}; S^l_{t-1})``;
  ``C^l_t = T_t + sigma(x_i + h_i) tanh(x_g + h_g)``; ``o = sigma(x_o + h_o + m_o)`` (reads the
  incoming memory); ``H^l_t = o tanh(W_1x1*[C^l_t, M^l_t])``.

  MIM-N's input is a cascade: ``u^2_t = H^1_t - H^1_{t-1}`` and ``u^l_t = D^{l-1}_t`` for
  ``l > 2`` (layer 3's MIM-N reads layer 2's MIM-N output, not ``H^2_t - H^2_{t-1}``); MIM-N
  convolves its own previous output ``D^l_{t-1}``. At the first step the release runs no MIM-N:
  ``D^l_0 = N^l_0 = 0``, so MIM-S reads zeros; MIM-N first runs at step 1 from zero states.

  MIM-N / MIM-S (input ``u``, second input ``v``, state ``Q``, per-pixel ``w_i, w_f, w_o``):
  ``[u_i, u_g, u_f, u_o] = W_u*u``, ``[v_i, v_g, v_f, v_o] = W_v*v``;
  ``Q_t = sigma(u_f + v_f + w_f o Q_{t-1}) Q_{t-1} + sigma(u_i + v_i + w_i o Q_{t-1})
  tanh(u_g + v_g)``; output ``sigma(u_o + v_o + w_o o Q_t) tanh(Q_t)``.

``"paper"``: the equations printed in the MIM paper, each bracket of gates from one convolution
of the concatenated inputs.

  ST-LSTM (PredRNN's): ``[i, f, o_x, g] = W1 * [X, H_{t-1}]``;
  ``C_t = sigma(f) C_{t-1} + sigma(i) tanh(g)``; ``[i', f', g'] = W2 * [X, M]``;
  ``M_t = sigma(f') M + sigma(i') tanh(g')``; ``o = sigma(o_x + W3 * [C_t, M_t])``;
  ``H_t = o tanh(W_1x1 * [C_t, M_t])``.

  MIM block: ``[i, o_x, g] = W1 * [X, H^l_{t-1}]``;
  ``D_t = MIM-N(X - H^{l-1}_{t-1}; N_{t-1})``; ``T_t = MIM-S(D_t, C^l_{t-1}; S_{t-1})``;
  ``C^l_t = T_t + sigma(i) tanh(g)``; ``[i', f', g'] = W2 * [X, M^{l-1}_t]``;
  ``M^l_t = sigma(f') M^{l-1}_t + sigma(i') tanh(g')``; ``o = sigma(o_x + W3 * [C_t, M_t])``;
  ``H^l_t = o tanh(W_1x1 * [C_t, M_t])``. Every block's MIM-N reads its own lower layer's
  hidden-state difference (no cascade); at the first step the difference is taken against the
  zero initial state.

  MIM-N and MIM-S: ``[i, f, o, g] = W * [u, v]``; ``i = sigma(i + w_i o Q_{t-1})``;
  ``f = sigma(f + w_f o Q_{t-1})``; ``Q_t = f Q_{t-1} + i tanh(g)``; ``o = sigma(o + w_o o Q_t)``;
  output ``o tanh(Q_t)``. MIM-N: ``u = H^{l-1}_t - H^{l-1}_{t-1}``, ``v = Q = N`` (it convolves
  its state). MIM-S: ``u = D_t``, ``v = C^l_{t-1}``, ``Q = S``.

The per-pixel weights of both variants (``12 * hidden * H * W`` in 3 layers) dominate the
parameter count and fix the grid size: ``height`` and ``width`` must match the input.

Every state, the MIM-S state ``S`` included, is zero at the start of every :meth:`forward` call,
as in the TensorFlow release (a graph whose states start at zero in every run). The OpenSTL port
keeps ``S`` on the module across calls, so it leaks from one batch into the next, and detaches
it at every step (no gradient through ``S`` over time): a bug, not reproduced here.

Not taken from the release: its tensor layer norm on the convolution outputs (``layer_norm=True``
in its ``run.py``; OpenSTL makes a per-element ``LayerNorm`` optional and its configs turn it off)
and its weight initialization (Glorot-uniform peepholes, ``U(-0.001, 0.001)`` MIM-N filters).
Here peephole weights start at 0, forget-gate biases at 1, other weights at PyTorch's default.

Parameters at 3 layers of 32 channels, 3 x 3 filters, 128 x 128: released 6,873,570 (paper table
6.8M, +1.1%), paper 6,938,914 (+2.0%).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from dpocc.models.base import Prediction
from dpocc.models.ops import Conv1x1
from dpocc.models.recurrent import RecurrentForecaster, check_positive_int, conv2d
from dpocc.models.variants import check_variant

__all__ = [
    "MIM",
    "MIMBlock",
    "PeepholeModule",
    "ReleasedMIMBlock",
    "ReleasedPeepholeModule",
    "ReleasedSpatioTemporalLSTMCell",
    "SpatioTemporalLSTMCell",
]


class SpatioTemporalLSTMCell(nn.Module):
    """PredRNN's ST-LSTM, MIM's first layer (paper variant)."""

    def __init__(self, in_channels: int, hidden: int, kernel_size: int) -> None:
        super().__init__()
        self.hidden = hidden
        self.temporal = conv2d(in_channels + hidden, 4 * hidden, kernel_size)  # [i, f, o, g]
        self.spatial = conv2d(in_channels + hidden, 3 * hidden, kernel_size)  # [i', f', g']
        self.output_gate = conv2d(2 * hidden, hidden, kernel_size)
        self.cell_output = Conv1x1(2 * hidden, hidden)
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
    """MIM-N / MIM-S, paper variant: a ConvLSTM with per-pixel peepholes (module docstring).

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
    """A MIM block, paper variant: ST-LSTM whose forget gate is MIM-N -> MIM-S."""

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
        self.cell_output = Conv1x1(2 * hidden, hidden)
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


class ReleasedSpatioTemporalLSTMCell(nn.Module):
    """MIM's first layer as released: an ST-LSTM with shared x-weights (module docstring)."""

    def __init__(self, in_channels: int, hidden: int, kernel_size: int) -> None:
        super().__init__()
        self.hidden = hidden
        self.input_conv = conv2d(in_channels, 4 * hidden, kernel_size)  # X: [i, g, f, o]
        self.hidden_conv = conv2d(hidden, 4 * hidden, kernel_size)  # H_{t-1}: [i, g, f, o]
        self.memory_conv = conv2d(hidden, 4 * hidden, kernel_size)  # M: [i', g', f', o]
        self.cell_output = Conv1x1(2 * hidden, hidden)  # W_1x1
        with torch.no_grad():  # f and f' start at a total bias of 1 (released: + 1)
            self.input_conv.bias[2 * hidden : 3 * hidden].fill_(1.0)
            self.hidden_conv.bias[2 * hidden : 3 * hidden].zero_()
            self.memory_conv.bias[2 * hidden : 3 * hidden].zero_()

    def forward(self, x: Tensor, h: Tensor, c: Tensor, m: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """``x (B, C_in, H, W)``, ``h, c, m (B, hidden, H, W)`` -> new ``(h, c, m)``."""
        k = self.hidden
        x_i, x_g, x_f, x_o = self.input_conv(x).split(k, dim=1)
        h_i, h_g, h_f, h_o = self.hidden_conv(h).split(k, dim=1)
        m_i, m_g, m_f, m_o = self.memory_conv(m).split(k, dim=1)
        o = torch.sigmoid(x_o + h_o + m_o)
        c = torch.addcmul(
            torch.sigmoid(x_f + h_f) * c, torch.sigmoid(x_i + h_i), torch.tanh(x_g + h_g)
        )
        m = torch.addcmul(
            torch.sigmoid(x_f + m_f) * m, torch.sigmoid(x_i + m_i), torch.tanh(x_g + m_g)
        )
        h = o * torch.tanh(self.cell_output(torch.cat([c.to(m.dtype), m], dim=1)))
        return h, c, m


class ReleasedPeepholeModule(nn.Module):
    """MIM-N / MIM-S as released: a ConvLSTM with per-pixel peepholes (module docstring).

    Args:
        in_channels: channels of the input ``u``.
        hidden: channels of the second input ``v``, the state ``Q`` and the output.
        kernel_size: filter size.
        height, width: grid size of the per-pixel weights.
    """

    def __init__(
        self, in_channels: int, hidden: int, kernel_size: int, height: int, width: int
    ) -> None:
        super().__init__()
        self.hidden = hidden
        self.input_conv = conv2d(in_channels, 4 * hidden, kernel_size)  # u: [i, g, f, o]
        self.state_conv = conv2d(hidden, 4 * hidden, kernel_size)  # v: [i, g, f, o]
        self.peep_i = nn.Parameter(torch.zeros(hidden, height, width))
        self.peep_f = nn.Parameter(torch.zeros(hidden, height, width))
        self.peep_o = nn.Parameter(torch.zeros(hidden, height, width))
        with torch.no_grad():  # f starts at a total bias of 1 (released: + 1)
            self.input_conv.bias[2 * hidden : 3 * hidden].fill_(1.0)
            self.state_conv.bias[2 * hidden : 3 * hidden].zero_()

    def forward(self, u: Tensor, v: Tensor, q: Tensor) -> tuple[Tensor, Tensor]:
        """``u (B, C_in, H, W)``, ``v, q (B, hidden, H, W)`` -> ``(output, new q)``."""
        z_i, z_g, z_f, z_o = (self.input_conv(u) + self.state_conv(v)).split(self.hidden, dim=1)
        i = torch.sigmoid(torch.addcmul(z_i, self.peep_i, q))
        f = torch.sigmoid(torch.addcmul(z_f, self.peep_f, q))
        q = torch.addcmul(f * q, i, torch.tanh(z_g))
        o = torch.sigmoid(torch.addcmul(z_o, self.peep_o, q))
        return o * torch.tanh(q), q


class ReleasedMIMBlock(nn.Module):
    """A MIM block as released, with its MIM-N and MIM-S (module docstring).

    Args:
        in_channels: channels of the layer input ``X`` and of MIM-N's input ``u``.
        hidden: channels of every state.
        kernel_size: filter size of every convolution but the 1 x 1 ``W_1x1``.
        height, width: grid size of the per-pixel weights.
    """

    def __init__(
        self, in_channels: int, hidden: int, kernel_size: int, height: int, width: int
    ) -> None:
        super().__init__()
        self.hidden = hidden
        self.input_conv = conv2d(in_channels, 4 * hidden, kernel_size)  # X: [i, g, f', o]
        self.hidden_conv = conv2d(hidden, 3 * hidden, kernel_size)  # H^l_{t-1}: [i, g, o]
        self.memory_conv = conv2d(hidden, 4 * hidden, kernel_size)  # M: [i', g', f', o]
        self.non_stationary = ReleasedPeepholeModule(
            in_channels, hidden, kernel_size, height, width
        )
        self.stationary = ReleasedPeepholeModule(hidden, hidden, kernel_size, height, width)
        self.cell_output = Conv1x1(2 * hidden, hidden)  # W_1x1
        with torch.no_grad():  # f' starts at a total bias of 1 (released: + 1)
            self.input_conv.bias[2 * hidden : 3 * hidden].fill_(1.0)
            self.memory_conv.bias[2 * hidden : 3 * hidden].zero_()

    def forward(
        self,
        x: Tensor,
        u: Tensor,
        h: Tensor,
        c: Tensor,
        m: Tensor,
        d: Tensor,
        n: Tensor,
        s: Tensor,
        started: Tensor,
    ) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor, Tensor]:
        """One step.

        Args:
            x: ``H^{l-1}_t (B, C_in, H, W)``.
            u: MIM-N's input ``u^l_t (B, C_in, H, W)``.
            h, c: ``H^l_{t-1}``, ``C^l_{t-1}`` ``(B, hidden, H, W)``.
            m: the incoming memory ``M^{l-1}_t (B, hidden, H, W)``.
            d, n: MIM-N's previous output ``D^l_{t-1}`` and state ``N^l_{t-1}``.
            s: MIM-S's state ``S^l_{t-1}``.
            started: ``(B, 1, 1, 1)``, 0 at the first step (MIM-N does not run) and 1 after.

        Returns:
            New ``(h, c, m, d, n, s)``, each ``(B, hidden, H, W)``.
        """
        k = self.hidden
        x_i, x_g, x_f, x_o = self.input_conv(x).split(k, dim=1)
        h_i, h_g, h_o = self.hidden_conv(h).split(k, dim=1)
        m_i, m_g, m_f, m_o = self.memory_conv(m).split(k, dim=1)
        o = torch.sigmoid(x_o + h_o + m_o)
        m = torch.addcmul(
            torch.sigmoid(x_f + m_f) * m, torch.sigmoid(x_i + m_i), torch.tanh(x_g + m_g)
        )
        d_new, n_new = self.non_stationary(u, d, n)
        d, n = d_new * started, n_new * started
        t_out, s = self.stationary(d, c, s)
        c = torch.addcmul(t_out, torch.sigmoid(x_i + h_i), torch.tanh(x_g + h_g))
        h = o * torch.tanh(self.cell_output(torch.cat([c.to(m.dtype), m], dim=1)))
        return h, c, m, d, n, s


class MIM(RecurrentForecaster):
    """MIM forecaster.

    Args:
        height, width: grid size in cells (fixed by the per-pixel peephole weights; the data
            grid is 128 x 128).
        n_layers: layers (paper baseline: 3): one ST-LSTM, then MIM blocks.
        hidden_channels: channels of every state (32).
        kernel_size: filter size (3).
        variant: ``"released"`` (the authors' released equations, default) or ``"paper"`` (the
            printed ones); see the module docstring.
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
        variant: str = "released",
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
        self.variant = check_variant(variant, name)
        self.channels_last = bool(channels_last)
        self.checkpoint = bool(checkpoint)
        nh, k = self.hidden, self.kernel_size
        released = self.variant == "released"
        first = ReleasedSpatioTemporalLSTMCell if released else SpatioTemporalLSTMCell
        block = ReleasedMIMBlock if released else MIMBlock
        self.first = first(2, nh, k)
        self.blocks = nn.ModuleList(
            block(nh, nh, k, self.height, self.width) for _ in range(self.n_layers - 1)
        )
        self.readout = Conv1x1(nh, 2)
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
        """Zeros: ``(H^1..H^L, C^1..C^L, M, N^2..N^L, S^2..S^L)``, each ``(b, hidden, h, w)``,
        then for the released variant ``D^2..D^L`` (MIM-N outputs) and the ``(b, 1, 1, 1)``
        first-step flag; the cell and module states ``C, N, S, D`` are at least float32."""
        cell = torch.promote_types(dtype, torch.float32)
        n, nh = self.n_layers, self.hidden
        hs = [self.zeros(b, nh, h, w, dtype, device) for _ in range(n)]
        cs = [self.zeros(b, nh, h, w, cell, device) for _ in range(n)]
        m = self.zeros(b, nh, h, w, dtype, device)
        ns = [self.zeros(b, nh, h, w, cell, device) for _ in range(n - 1)]
        ss = [self.zeros(b, nh, h, w, cell, device) for _ in range(n - 1)]
        if self.variant == "paper":
            return (*hs, *cs, m, *ns, *ss)
        ds = [self.zeros(b, nh, h, w, cell, device) for _ in range(n - 1)]
        started = torch.zeros(b, 1, 1, 1, dtype=cell, device=device)
        return (*hs, *cs, m, *ns, *ss, *ds, started)

    def step(self, frame: Tensor, *state: Tensor) -> tuple[Tensor, ...]:
        """``frame (B, 2, H, W)`` and the states -> ``(H^L, *new states)``."""
        n = self.n_layers
        hs, cs = list(state[:n]), list(state[n : 2 * n])
        m = state[2 * n]
        ns = list(state[2 * n + 1 : 3 * n])
        ss = list(state[3 * n : 4 * n - 1])
        dtype = hs[0].dtype
        h_new, cs[0], m = self.first(frame, hs[0], cs[0], m)
        new_hs = [h_new.to(dtype)]
        m = m.to(dtype)
        if self.variant == "paper":
            for j, block in enumerate(self.blocks, start=1):
                h_new, cs[j], m, ns[j - 1], ss[j - 1] = block(
                    new_hs[j - 1], hs[j - 1], hs[j], cs[j], m, ns[j - 1], ss[j - 1]
                )
                new_hs.append(h_new.to(dtype))
                m = m.to(dtype)
            return (new_hs[-1], *new_hs, *cs, m, *ns, *ss)
        ds, started = list(state[4 * n - 1 : 5 * n - 2]), state[5 * n - 2]
        u = new_hs[0] - hs[0]  # layer 2's MIM-N reads H^1_t - H^1_{t-1}
        for j, block in enumerate(self.blocks, start=1):
            h_new, cs[j], m, ds[j - 1], ns[j - 1], ss[j - 1] = block(
                new_hs[j - 1], u, hs[j], cs[j], m, ds[j - 1], ns[j - 1], ss[j - 1], started
            )
            new_hs.append(h_new.to(dtype))
            m = m.to(dtype)
            u = ds[j - 1]  # the cascade: the next MIM-N reads this one's output D^j_t
        return (new_hs[-1], *new_hs, *cs, m, *ns, *ss, *ds, torch.ones_like(started))
