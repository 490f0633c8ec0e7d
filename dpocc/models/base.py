"""What every forecasting network shares: the output record, the input checks, valid masses.

Conventions (SPEC sections 2 and 5):

* Inputs are eOGM sequences ``masses (B, T, 2, H, W)``: channel 0 m(O), channel 1 m(F), unitless
  in [0, 1]. The double prong also takes the binary dynamic mask ``(B, T, H, W)``.
* Output index ``t`` is the model's estimate of frame ``t`` computed from frames ``< t`` only;
  index 0 is the estimate from no frames at all.
* ``extrap_start=None`` is teacher forcing (every input is ground truth). ``extrap_start=s``
  replaces the ground-truth inputs from step ``s`` on by the model's own predictions, so no output
  depends on a ground-truth frame at or after ``s``.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor, nn
from torch.utils.checkpoint import checkpoint as _checkpoint

__all__ = [
    "Forecaster",
    "Prediction",
    "compute_dtype",
    "valid_masses",
]


@dataclass
class Prediction:
    """What a :class:`Forecaster` returns.

    Attributes:
        masses: ``(B, T, 2, H, W)`` predicted masses; index ``t`` is the estimate of frame ``t``
            from frames ``< t``, index 0 the estimate from no frames.
        static: ``(B, T, 2, H, W)`` static-prong prediction (:class:`DoubleProng` only).
        dynamic: ``(B, T, 2, H, W)`` dynamic-prong prediction (:class:`DoubleProng` only).
        conflict: ``(B, T, H, W)`` Dempster conflict ``K`` of the prong fusion
            (:class:`DoubleProng` only); ``dpocc.evidential.renormalize(masses, conflict)`` turns an
            unnormalized fusion into the normalized one.
        errors: PredNet error units, one tensor per layer, ``(B, T, 2 * S_l, H / 2**l, W / 2**l)``
            (``S_l`` the layer's stack size), or None for networks without error units.
    """

    masses: Tensor
    static: Tensor | None = None
    dynamic: Tensor | None = None
    conflict: Tensor | None = None
    errors: list[Tensor] | None = None


def valid_masses(raw: Tensor) -> Tensor:
    """Map raw network outputs to valid masses: the one projection every model applies.

    Each channel goes through ``relu`` and is clipped at 1 (PredNet's layer-0 activation and
    ``pixel_max`` clip, SPEC section 5), then both channels are divided by
    ``max(1, m(O) + m(F))``, so the result is non-negative with ``m(O) + m(F) <= 1`` whatever the
    input. Cells whose two channels already sum to at most 1 pass through unchanged.

    Args:
        raw: ``(..., 2, H, W)`` any real values.

    Returns:
        ``(..., 2, H, W)`` valid masses of the same dtype.
    """
    m = raw.clamp(0.0, 1.0)
    return m / m.sum(dim=-3, keepdim=True).clamp_min(1.0)


def compute_dtype(x: Tensor) -> torch.dtype:
    """The dtype convolutions run in: the autocast dtype when autocast is on, else ``x.dtype``."""
    device = x.device.type
    if torch.is_autocast_enabled(device):
        return torch.get_autocast_dtype(device)
    return x.dtype


class Forecaster(nn.Module, abc.ABC):
    """Common base of the four networks.

    Attributes:
        needs_mask: whether :meth:`forward` needs the dynamic mask (the double prong).
        downsampling: H and W must be divisible by it.
        has_dynamic_output: whether the :class:`Prediction` carries static/dynamic prong outputs.
    """

    needs_mask: bool = False
    downsampling: int = 1
    has_dynamic_output: bool = False

    @abc.abstractmethod
    def forward(
        self, masses: Tensor, mask: Tensor | None = None, *, extrap_start: int | None = None
    ) -> Prediction:
        """Predict every frame of a sequence.

        Args:
            masses: ``(B, T, 2, H, W)`` input eOGMs.
            mask: ``(B, T, H, W)`` binary dynamic mask; required when ``needs_mask``, ignored
                otherwise.
            extrap_start: None for teacher forcing; ``s`` in ``[0, T]`` to feed the model's own
                predictions instead of the frames from step ``s`` on.
        """

    def check_inputs(
        self, masses: Tensor, mask: Tensor | None, extrap_start: int | None
    ) -> tuple[int, int, int, int]:
        """Validate the arguments of :meth:`forward`; return ``(B, T, H, W)``."""
        name = type(self).__name__
        if not isinstance(masses, Tensor):
            raise TypeError(f"{name}: masses must be a torch.Tensor, got {type(masses).__name__}")
        if masses.ndim != 5 or masses.shape[2] != 2:
            raise ValueError(
                f"{name}: masses must have shape (B, T, 2, H, W) with channel 0 = m(O) and "
                f"channel 1 = m(F), got {tuple(masses.shape)}"
            )
        if not masses.is_floating_point():
            raise TypeError(f"{name}: masses must be floating point, got dtype {masses.dtype}")
        b, t, _, h, w = masses.shape
        if t < 1:
            raise ValueError(f"{name}: masses has T = 0 frames, need at least 1")
        d = self.downsampling
        if h % d or w % d:
            raise ValueError(
                f"{name}: grid height and width must be divisible by downsampling = {d}, "
                f"got H = {h}, W = {w}"
            )
        if extrap_start is not None:
            if isinstance(extrap_start, bool) or not isinstance(extrap_start, int):
                raise TypeError(
                    f"{name}: extrap_start must be an int or None, got {extrap_start!r}"
                )
            if not 0 <= extrap_start <= t:
                raise ValueError(
                    f"{name}: extrap_start must lie in [0, T = {t}], got {extrap_start}"
                )
        if self.needs_mask:
            if mask is None:
                raise ValueError(f"{name} needs the dynamic mask (B, T, H, W), got mask=None")
            if tuple(mask.shape) != (b, t, h, w):
                raise ValueError(
                    f"{name}: mask must have shape (B, T, H, W) = {(b, t, h, w)} to match "
                    f"masses, got {tuple(mask.shape)}"
                )
        return b, t, h, w

    def run_step(self, step: Any, use_checkpoint: bool, *args: Tensor) -> Any:
        """Call ``step(*args)``, through activation checkpointing when asked and grads are on."""
        if use_checkpoint and torch.is_grad_enabled():
            return _checkpoint(step, *args, use_reentrant=False)
        return step(*args)
