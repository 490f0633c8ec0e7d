"""What every forecasting network shares: the output record, the input checks, valid masses.

Conventions (docs/decisions.md, "Mass tensors" and "Networks"):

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
    "OUTPUTS",
    "RESIDUAL_FLOOR",
    "Forecaster",
    "Prediction",
    "check_output",
    "compute_dtype",
    "output_masses",
    "residual_masses",
    "valid_masses",
]

OUTPUTS = ("residual", "paper")
"""The output heads of every network (``model.output``):

* ``residual`` (default): the network's two raw output channels are corrections of the log-masses
  of the latest frame it has (:func:`residual_masses`); the output convolution starts at zero,
  so an untrained network predicts persistence. Always a valid mass, and differentiable
  everywhere.
* ``paper``: the raw outputs are the masses themselves, projected by :func:`valid_masses`
  (relu and clip, the PredNet authors' layer-0 activation). Its gradient is zero wherever a raw
  output leaves ``[0, 1]``; a network whose outputs all fall below 0 stops learning for good
  (docs/models.md, "Output head").
"""

RESIDUAL_FLOOR = 1e-3
"""Mass added to each of m(O), m(F), m(Theta) of the base frame before its logarithm in
:func:`residual_masses`. It bounds the logits (a base mass of 0 gives log(0.001) = -6.9), so a
finite correction moves any cell to any mass; and it is small, so persistence holds nearly
exactly under recursion (a zero correction fed back 15 times moves a vacuous cell to
m(O) = m(F) = 0.015, against 0.12 with a floor of 0.01: mass that the double prong's fusion would
otherwise take as evidence)."""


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

    Each channel goes through ``relu`` and is clipped at 1 (the released PredNet's layer-0
    activation and ``pixel_max`` clip), then both channels are divided by ``max(1, m(O) + m(F))``
    (docs/decisions.md, "Output head"), so the result is non-negative with ``m(O) + m(F) <= 1``
    whatever the input. Cells whose two channels already sum to at most 1 pass through
    unchanged.

    Args:
        raw: ``(..., 2, H, W)`` any real values.

    Returns:
        ``(..., 2, H, W)`` valid masses of the same dtype.
    """
    m = raw.clamp(0.0, 1.0)
    return m / m.sum(dim=-3, keepdim=True).clamp_min(1.0)


def residual_masses(delta: Tensor, base: Tensor, floor: float = RESIDUAL_FLOOR) -> Tensor:
    """Masses from corrections of the log-masses of a base frame.

    With ``b = (m(O), m(F), m(Theta))`` of ``base`` (``m(Theta) = 1 - m(O) - m(F)``), the result
    is ``softmax(log(b + floor) + (delta_O, delta_F, 0))`` over the three focal sets, returned as
    ``(m(O), m(F))``. ``delta = 0`` gives ``(b + floor) / (1 + 3 floor)``: the base frame, pulled
    very slightly towards the uniform mass. The result is a valid mass for any ``delta``, and its
    gradient with respect to ``delta`` is nowhere zero (``d m(A) / d delta_A = m(A) (1 - m(A))``;
    in float32 it rounds to zero only once one logit leads the others by more than about 16).

    Args:
        delta: ``(..., 2, H, W)`` raw network outputs (any real values).
        base: ``(..., 2, H, W)`` valid masses of the latest frame the network has seen (its
            input or, when extrapolating, its own previous prediction).
        floor: see :data:`RESIDUAL_FLOOR`.

    Returns:
        ``(..., 2, H, W)`` valid masses in ``delta``'s dtype promoted to at least float32.
    """
    work = torch.promote_types(delta.dtype, torch.float32)
    b = base.to(work).clamp(0.0, 1.0)
    theta = (1.0 - b.sum(dim=-3, keepdim=True)).clamp_min(0.0)
    logits = torch.cat([torch.log(b + floor) + delta.to(work), torch.log(theta + floor)], dim=-3)
    # Kept in float32 under autocast: bf16 rounding of m(O) and m(F) alone can exceed 1 in sum.
    return torch.softmax(logits, dim=-3).narrow(-3, 0, 2)


def check_output(value: object, owner: str) -> str:
    """Return ``value`` if it names an output head (:data:`OUTPUTS`), else raise naming it."""
    if value not in OUTPUTS:
        raise ValueError(f"{owner}: output must be one of {list(OUTPUTS)}, got {value!r}")
    return str(value)


def output_masses(raw: Tensor, base: Tensor, output: str) -> Tensor:
    """The output head: :func:`residual_masses` of ``raw`` over ``base``, or
    :func:`valid_masses` of ``raw`` for ``output="paper"``. Shapes ``(..., 2, H, W)``."""
    if output == "residual":
        return residual_masses(raw, base)
    return valid_masses(raw)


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
