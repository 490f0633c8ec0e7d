"""Operations of the recurrent cells written for speed on CPU.

A 1 x 1 convolution at batch < 16 on one thread is not sent to oneDNN: ATen falls back to its
``_slow_conv2d`` im2col path (76 calls per MIM training step at the demo's size, forward and
backward). :class:`Conv1x1` computes it as a matrix product over the channels of each cell
instead, with the convolution's own parameters, so it is the same function and loads the same
state dict.
"""

from __future__ import annotations

import torch.nn.functional as F
from torch import Tensor, nn

__all__ = ["Conv1x1"]


class Conv1x1(nn.Conv2d):
    """A 1 x 1 convolution with bias (``nn.Conv2d(c_in, c_out, 1)``, the same parameters).

    ``forward(x (B, C_in, H, W)) -> (B, C_out, H, W)``. On CPU it runs as ``F.linear`` over the
    channels of each cell (``x`` viewed as ``(B, H, W, C_in)``: no copy for a channels-last
    ``x``) and returns a channels-last tensor; elsewhere it is ``nn.Conv2d``'s forward.
    """

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__(in_channels, out_channels, 1)

    def forward(self, x: Tensor) -> Tensor:
        if x.device.type != "cpu":
            return super().forward(x)
        weight = self.weight.reshape(self.out_channels, self.in_channels)
        y = F.linear(x.permute(0, 2, 3, 1), weight, self.bias)
        return y.permute(0, 3, 1, 2)
