"""The training loss ``L = L_d + alpha * L_f`` (paper, eq. 3-5; docs/decisions.md, "Loss").

- ``L_f``: per predicted frame, the spatial **mean** over cells of ``|m - m_hat|`` for A in {O, F}
  (``m_hat`` the full, fused prediction).
- ``L_d``: per predicted frame, the spatial **sum** over cells of ``|M_d * m - m_hat_d|`` for A in
  {O, F} (``m_hat_d`` the dynamic prong's prediction, ``M_d`` the target's dynamic mask). The sum
  keeps the dynamic prong from predicting all-zero on sparse inputs.
- Both are averaged over the two channels and over the predicted time steps, and over the batch.

Because ``L_d`` sums and ``L_f`` averages over the ``H x W`` cells, their ratio grows with the
number of cells: the paper's ``alpha = 10`` was chosen on 128 x 128 grids, and on a 48 x 48 grid
the same alpha gives ``L_d`` 7.1 times less weight (16 times on 32 x 32). ``dynamic_cells = N``
rescales ``L_d``'s sum to ``N`` cells, ``L_d * N / (H W)``; ``N = 16384`` (128 x 128) keeps the
paper's balance on any grid (docs/double_prong.md, "Loss balance"). None: the plain sum.

Networks without a dynamic output train on ``alpha * L_f`` plus, optionally, a masked term
``masked_weight * L_m`` with ``L_m`` the spatial sum of ``|M_d * m - M_d * m_hat|`` (off by
default).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

__all__ = ["LossTerms", "forecast_loss"]


@dataclass
class LossTerms:
    """Scalar loss terms (unitless mass errors)."""

    total: torch.Tensor
    full: torch.Tensor
    dynamic: torch.Tensor | None = None
    masked: torch.Tensor | None = None


def _check(name: str, x: torch.Tensor, like: torch.Tensor) -> None:
    if x.shape != like.shape:
        raise ValueError(f"{name} has shape {tuple(x.shape)}, expected {tuple(like.shape)}")


def forecast_loss(
    target: torch.Tensor,
    mask: torch.Tensor,
    prediction: torch.Tensor,
    dynamic_prediction: torch.Tensor | None = None,
    *,
    alpha: float = 10.0,
    masked_weight: float = 0.0,
    dynamic_cells: int | None = None,
) -> LossTerms:
    """Compute ``L = L_d + alpha * L_f`` on the predicted frames.

    Args:
        target: true masses ``(B, T, 2, H, W)`` of the predicted frames.
        mask: the target's binary dynamic mask ``(B, T, H, W)``.
        prediction: full predicted masses ``(B, T, 2, H, W)``.
        dynamic_prediction: the dynamic prong's masses ``(B, T, 2, H, W)``, or None for networks
            without a dynamic output.
        alpha: weight of the full term (the paper's 10, IV-B).
        masked_weight: weight of the optional masked term, for networks without a dynamic output.
        dynamic_cells: None, or the number of cells ``N`` that ``L_d``'s spatial sum is
            rescaled to (``L_d * N / (H W)``; module docstring).

    Returns:
        :class:`LossTerms` with the total and each term (already averaged as described above).
    """
    if target.ndim != 5 or target.shape[2] != 2:
        raise ValueError(f"target must be (B, T, 2, H, W) masses, got {tuple(target.shape)}")
    _check("prediction", prediction, target)
    if mask.shape != target.shape[:2] + target.shape[3:]:
        raise ValueError(
            f"mask has shape {tuple(mask.shape)}, expected (B, T, H, W) = "
            f"{tuple(target.shape[:2] + target.shape[3:])}"
        )
    if alpha < 0:
        raise ValueError(f"alpha must be >= 0, got {alpha}")
    if dynamic_cells is not None and (
        isinstance(dynamic_cells, bool) or not isinstance(dynamic_cells, int) or dynamic_cells < 1
    ):
        raise ValueError(f"dynamic_cells must be None or an int >= 1, got {dynamic_cells!r}")
    m_d = mask.to(target.dtype).unsqueeze(2)
    full = (target - prediction).abs().mean(dim=(-2, -1)).mean()
    total = alpha * full
    dynamic = masked = None
    if dynamic_prediction is not None:
        _check("dynamic_prediction", dynamic_prediction, target)
        dynamic = (m_d * target - dynamic_prediction).abs().sum(dim=(-2, -1)).mean()
        if dynamic_cells is not None:
            dynamic = dynamic * (dynamic_cells / (target.shape[-2] * target.shape[-1]))
        total = total + dynamic
    if masked_weight > 0:
        masked = (m_d * (target - prediction)).abs().sum(dim=(-2, -1)).mean()
        total = total + masked_weight * masked
    return LossTerms(total=total, full=full, dynamic=dynamic, masked=masked)
