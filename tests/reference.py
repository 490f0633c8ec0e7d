"""Reference PredNet with four separate gate convolutions, for tests and benchmarks only.

This is the PredNet of :mod:`dpocc.models.prednet` written the way a direct port of the Keras
layer computes it: one convolution per gate (``i``, ``f``, ``g``, ``o``), default NCHW layout,
no attention to dtypes under autocast. It exists to check that the fused gate convolution is the
same function (``from_fused`` copies the weights) and to measure what the fusion gains; the
models meant for use are in :mod:`dpocc.models`.

Test code, not part of the dpocc package: the tests import it as ``reference`` (pytest puts
``tests/`` on the path, ``pythonpath`` in pyproject.toml), and ``benchmarks/bench_models.py``
puts ``tests/`` on ``sys.path`` to import it the same way.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from dpocc.models.base import Forecaster, Prediction, valid_masses
from dpocc.models.double_prong import DoubleProng
from dpocc.models.prednet import PredNet, hard_sigmoid, normalize_layer_ints

__all__ = ["SeparateGatePredNet", "separate_gate_double_prong"]

GATES = ("i", "f", "o", "g")
"""Gate names in the order of the fused convolution's output blocks."""


class SeparateGatePredNet(Forecaster):
    """PredNet with one convolution per gate; same arguments and outputs as :class:`PredNet`.

    ``forward(masses (B, T, 2, H, W), mask=None, *, extrap_start=None) -> Prediction`` with the
    same time indexing, extrapolation rule and dilation rule as :class:`PredNet`.
    """

    def __init__(
        self,
        stack_sizes: Sequence[int] = (2, 48, 96),
        r_stack_sizes: Sequence[int] | None = None,
        dilation: int | Sequence[int] = 1,
        kernel_size: int = 3,
    ) -> None:
        super().__init__()
        name = type(self).__name__
        stack = normalize_layer_ints(tuple(stack_sizes), len(stack_sizes), "stack_sizes", name)
        n = len(stack)
        r_stack = normalize_layer_ints(
            stack if r_stack_sizes is None else r_stack_sizes, n, "r_stack_sizes", name
        )
        dil = normalize_layer_ints(dilation, n, "dilation", name)
        self.stack_sizes, self.r_stack_sizes, self.dilation = stack, r_stack, dil
        self.kernel_size = kernel_size
        self.n_layers = n
        self.downsampling = 2 ** (n - 1)
        pad = kernel_size // 2
        self.gate_convs = nn.ModuleDict({gate: nn.ModuleList() for gate in GATES})
        self.ahat = nn.ModuleList()
        self.target = nn.ModuleList()
        for layer in range(n):
            c_in = 2 * stack[layer] + r_stack[layer] + (r_stack[layer + 1] if layer < n - 1 else 0)
            for gate in GATES:
                self.gate_convs[gate].append(
                    nn.Conv2d(
                        c_in,
                        r_stack[layer],
                        kernel_size,
                        padding=dil[layer] * pad,
                        dilation=dil[layer],
                    )
                )
            self.ahat.append(
                nn.Conv2d(
                    r_stack[layer],
                    stack[layer],
                    kernel_size,
                    padding=dil[layer] * pad,
                    dilation=dil[layer],
                )
            )
            if layer < n - 1:
                self.target.append(
                    nn.Conv2d(
                        2 * stack[layer],
                        stack[layer + 1],
                        kernel_size,
                        padding=dil[layer] * pad,
                        dilation=dil[layer],
                    )
                )

    @classmethod
    def from_fused(cls, fused: PredNet) -> SeparateGatePredNet:
        """A separate-gate network computing the same function as ``fused`` (weights copied)."""
        ref = cls(fused.stack_sizes, fused.r_stack_sizes, fused.dilation, fused.kernel_size)
        ref.to(next(fused.parameters()).dtype)
        with torch.no_grad():
            for layer, conv in enumerate(fused.gates):
                k = fused.r_stack_sizes[layer]
                for j, gate in enumerate(GATES):
                    ref.gate_convs[gate][layer].weight.copy_(conv.weight[j * k : (j + 1) * k])
                    ref.gate_convs[gate][layer].bias.copy_(conv.bias[j * k : (j + 1) * k])
            ref.ahat.load_state_dict(fused.ahat.state_dict())
            ref.target.load_state_dict(fused.target.state_dict())
        return ref

    def forward(
        self, masses: Tensor, mask: Tensor | None = None, *, extrap_start: int | None = None
    ) -> Prediction:
        """See :class:`PredNet`."""
        b, t_len, h, w = self.check_inputs(masses, mask, extrap_start)
        n = self.n_layers
        zeros = [
            (
                masses.new_zeros(b, self.r_stack_sizes[layer], h >> layer, w >> layer),
                masses.new_zeros(b, 2 * self.stack_sizes[layer], h >> layer, w >> layer),
            )
            for layer in range(n)
        ]
        r_prev = [z[0] for z in zeros]
        c_prev = [z[0] for z in zeros]
        e_prev = [z[1] for z in zeros]
        previous = torch.zeros_like(masses[:, 0])
        predictions, errors = [], [[] for _ in range(n)]
        for t in range(t_len):
            a = previous if extrap_start is not None and t >= extrap_start else masses[:, t]
            r, c = [None] * n, [None] * n
            up = None
            for layer in reversed(range(n)):
                inputs = [r_prev[layer], e_prev[layer]] + ([] if up is None else [up])
                x = torch.cat(inputs, dim=1)
                i = hard_sigmoid(self.gate_convs["i"][layer](x))
                f = hard_sigmoid(self.gate_convs["f"][layer](x))
                o = hard_sigmoid(self.gate_convs["o"][layer](x))
                g = torch.tanh(self.gate_convs["g"][layer](x))
                c[layer] = f * c_prev[layer] + i * g
                r[layer] = o * torch.tanh(c[layer])
                if layer > 0:
                    up = F.interpolate(r[layer], scale_factor=2.0, mode="nearest")
            e = []
            for layer in range(n):
                ahat = self.ahat[layer](r[layer])
                if layer == 0:
                    ahat = valid_masses(ahat)
                    previous = ahat
                else:
                    ahat = F.relu(ahat)
                e.append(torch.cat([F.relu(ahat - a), F.relu(a - ahat)], dim=1))
                if layer < n - 1:
                    a = F.max_pool2d(F.relu(self.target[layer](e[layer])), 2)
            r_prev, c_prev, e_prev = r, c, e
            predictions.append(previous)
            for layer in range(n):
                errors[layer].append(e[layer])
        return Prediction(
            masses=torch.stack(predictions, dim=1),
            errors=[torch.stack(el, dim=1) for el in errors],
        )


def separate_gate_double_prong(model: DoubleProng) -> DoubleProng:
    """A copy of ``model`` whose two prongs are :class:`SeparateGatePredNet` (same weights)."""
    copy = DoubleProng(
        static_stack_sizes=model.static_prong.stack_sizes,
        dynamic_stack_sizes=model.dynamic_prong.stack_sizes,
        static_r_stack_sizes=model.static_prong.r_stack_sizes,
        dynamic_r_stack_sizes=model.dynamic_prong.r_stack_sizes,
        static_dilation=model.static_prong.dilation,
        dynamic_dilation=model.dynamic_prong.dilation,
        kernel_size=model.static_prong.kernel_size,
    )
    copy.static_prong = SeparateGatePredNet.from_fused(model.static_prong)
    copy.dynamic_prong = SeparateGatePredNet.from_fused(model.dynamic_prong)
    return copy
