"""The time loop shared by the recurrent baselines (PredRNN++, MIM).

These networks read one frame per step and emit the next: step ``t`` (``t = 1 .. T-1``) reads
the frame ``t - 1`` and emits output ``t``, the estimate of frame ``t`` from frames ``< t``.
Output 0, the estimate from no frames, is the vacuous mass (all mass on the unknown set), which
is what no evidence means in Dempster-Shafer terms; its gradient is zero and the training code
never scores it. All recurrent states start at zero at every call (each sequence starts afresh).

With ``extrap_start = s`` the input of step ``t`` is the model's own output ``t - 1`` (its
estimate of frame ``t - 1``) once ``t - 1 >= s``; for ``s = 0`` the first input is the vacuous
output 0. No output then depends on a ground-truth frame at or after ``s``.
"""

from __future__ import annotations

import abc

import torch
from torch import Tensor, nn

from dpocc.models.base import Forecaster, Prediction, check_output, compute_dtype, output_masses

__all__ = ["RecurrentForecaster", "conv2d"]


def conv2d(c_in: int, c_out: int, kernel_size: int) -> nn.Conv2d:
    """``kernel_size x kernel_size`` convolution with bias and "same" padding."""
    return nn.Conv2d(c_in, c_out, kernel_size, padding=kernel_size // 2, bias=True)


def check_positive_int(value: object, field: str, owner: str, odd: bool = False) -> int:
    """Return ``value`` if it is a positive int (odd when asked), else raise naming ``field``."""
    if (
        isinstance(value, bool)
        or not isinstance(value, int)
        or value < 1
        or (odd and value % 2 == 0)
    ):
        kind = "an odd int >= 1" if odd else "an int >= 1"
        raise ValueError(f"{owner}: {field} must be {kind}, got {value!r}")
    return value


class RecurrentForecaster(Forecaster):
    """Base of the frame-in, frame-out recurrent baselines.

    Subclasses define :meth:`initial_state` and :meth:`step`, set ``self.readout`` (a
    convolution from the top hidden state to the 2 mass channels), ``self.channels_last`` and
    ``self.checkpoint``, and call :meth:`set_output`.

    The output head (:data:`dpocc.models.base.OUTPUTS`) maps the readout to masses: with
    ``"residual"`` (default) the readout corrects the log-masses of the step's input frame (the
    frame ``t - 1``, or the previous output when extrapolating) and starts at zero, so the
    untrained network predicts persistence; ``"paper"`` projects the readout itself with
    :func:`~dpocc.models.base.valid_masses`.
    """

    readout: nn.Conv2d
    channels_last: bool
    checkpoint: bool
    output: str

    def set_output(self, output: str) -> None:
        """Choose the output head; the residual head's readout starts at zero."""
        self.output = check_output(output, type(self).__name__)
        if self.output == "residual":
            nn.init.zeros_(self.readout.weight)
            nn.init.zeros_(self.readout.bias)

    @abc.abstractmethod
    def initial_state(
        self, b: int, h: int, w: int, dtype: torch.dtype, device: torch.device
    ) -> tuple[Tensor, ...]:
        """Zero recurrent states for a batch of ``b`` grids of ``h x w`` cells."""

    @abc.abstractmethod
    def step(self, frame: Tensor, *state: Tensor) -> tuple[Tensor, ...]:
        """One step: ``frame (B, 2, H, W)`` and the states in, ``(top_hidden, *new_state)`` out."""

    def zeros(self, b: int, c: int, h: int, w: int, dtype: torch.dtype, device: torch.device):
        """A zero state ``(b, c, h, w)`` in the layout the convolutions use."""
        fmt = torch.channels_last if self.channels_last else torch.contiguous_format
        return torch.empty(b, c, h, w, dtype=dtype, device=device, memory_format=fmt).zero_()

    def _step_and_read(self, frame: Tensor, *state: Tensor) -> tuple[Tensor, ...]:
        out = self.step(frame, *state)
        return (output_masses(self.readout(out[0]), frame, self.output), *out[1:])

    def forward(
        self, masses: Tensor, mask: Tensor | None = None, *, extrap_start: int | None = None
    ) -> Prediction:
        """Predict ``masses (B, T, 2, H, W)`` frame by frame; ``mask`` is ignored.

        Returns:
            :class:`Prediction` with ``masses (B, T, 2, H, W)`` in the input's dtype.
        """
        b, t_len, h, w = self.check_inputs(masses, mask, extrap_start)
        dtype = compute_dtype(masses)
        fmt = torch.channels_last if self.channels_last else torch.contiguous_format
        frames = masses.to(dtype)
        state = self.initial_state(b, h, w, dtype, masses.device)
        outputs = [torch.zeros_like(frames[:, 0], memory_format=fmt)]
        for t in range(1, t_len):
            if extrap_start is not None and t - 1 >= extrap_start:
                frame = outputs[t - 1]
            else:
                frame = frames[:, t - 1].contiguous(memory_format=fmt)
            out = self.run_step(self._step_and_read, self.checkpoint, frame, *state)
            outputs.append(out[0])
            state = out[1:]
        pred = torch.stack(outputs, dim=1).to(masses.dtype).contiguous()
        return Prediction(masses=pred)
