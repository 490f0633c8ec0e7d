"""What every metric checks of its grids, and the discretization thresholds they share.

The image similarity (:mod:`dpocc.metrics`) and the occupancy scores
(:mod:`dpocc.occupancy_scores`) both call a cell occupied when its p(O) is at least
:data:`OCCUPIED_THRESHOLD`, compared exactly in the grid's dtype (:func:`_round_up`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from dpocc.threads import work_threads

__all__ = ["FREE_THRESHOLD", "OCCUPIED_THRESHOLD"]

OCCUPIED_THRESHOLD = 0.85
"""IS discretization: a cell is occupied when p(O) >= 0.85.

Both thresholds are those of the implementation the paper cites (docs/decisions.md,
"Image similarity").
"""
FREE_THRESHOLD = 0.20
"""IS discretization: a cell is free when p(O) < 0.20, occluded in between."""


def _index(bad: torch.Tensor) -> list[int]:
    return [int(i) for i in torch.nonzero(bad, as_tuple=False)[0].tolist()]


def _unit_interval(x: torch.Tensor) -> bool:
    """True when every value of ``x`` is in [0, 1] (one fused min/max pass; NaN fails); at the
    caller's thread count."""
    if x.numel() == 0:
        return True
    lo, hi = torch.aminmax(x.detach())
    return bool(lo >= 0) and bool(hi <= 1)


def _in_unit_interval(x: torch.Tensor) -> bool:
    """:func:`_unit_interval` as a timed step of its own thread tuner (kind ``range_check``)."""
    if x.numel() == 0:
        return True
    with work_threads("range_check", x.device) as steps, steps.step(x.numel()):
        lo, hi = torch.aminmax(x.detach())
    return bool(lo >= 0) and bool(hi <= 1)


def _check_grid(x: Any, name: str, values: bool = True) -> torch.Tensor:
    """Check a p(O) grid ``(..., H, W)``: a float tensor and, with ``values``, finite and
    inside [0, 1]; the error names the first offending element."""
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor (..., H, W), got {type(x).__name__}")
    if x.ndim < 2:
        raise ValueError(
            f"{name} must have at least 2 dims (..., H, W), got shape {tuple(x.shape)}"
        )
    if x.shape[-1] == 0 or x.shape[-2] == 0:
        raise ValueError(f"{name} must have H >= 1 and W >= 1, got shape {tuple(x.shape)}")
    if not x.is_floating_point():
        raise ValueError(f"{name} must be a floating-point p(O) grid, got dtype {x.dtype}")
    if not values or _in_unit_interval(x):
        return x
    xd = x.detach()
    bad = ~torch.isfinite(xd)
    if bad.any():
        idx = _index(bad)
        raise ValueError(f"{name} must be finite, got {name}{idx} = {xd[tuple(idx)].item()}")
    bad = (xd < 0) | (xd > 1)
    idx = _index(bad)
    raise ValueError(
        f"{name} must hold probabilities in [0, 1], got {name}{idx} = {xd[tuple(idx)].item():.6g}"
    )


def _check_pair(target: Any, pred: Any, values: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
    target = _check_grid(target, "target", values)
    pred = _check_grid(pred, "pred", values)
    if pred.shape != target.shape:
        raise ValueError(
            f"pred must have the shape of target {tuple(target.shape)}, got {tuple(pred.shape)}"
        )
    return target, pred


def _check_mask(mask: Any, shape: torch.Size) -> torch.Tensor:
    """Check a binary dynamic mask of the target's shape; return it as bool."""
    if not isinstance(mask, torch.Tensor):
        raise TypeError(f"mask must be a torch.Tensor {tuple(shape)}, got {type(mask).__name__}")
    if mask.shape != shape:
        raise ValueError(
            f"mask must have the shape of target {tuple(shape)}, got {tuple(mask.shape)}"
        )
    if mask.dtype == torch.bool:
        return mask
    md = mask.detach()
    bad = (md != 0) & (md != 1)
    if bad.any():
        idx = _index(bad)
        raise ValueError(f"mask must be binary (0 or 1), got mask{idx} = {md[tuple(idx)].item()}")
    return md != 0


# ----------------------------------------------------------------------- squared errors


def _threshold(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise ValueError(f"{name} must be a number in [0, 1], got {value!r}")
    v = float(value)
    if not 0.0 <= v <= 1.0:
        raise ValueError(f"{name} must lie in [0, 1], got {v}")
    return v


def _round_up(value: float, dtype: torch.dtype) -> float:
    """Smallest number representable in ``dtype`` that is >= ``value``.

    With it, ``x >= _round_up(v)`` computed in ``dtype`` equals the exact ``x >= v`` for every
    ``x`` of that dtype, whatever the rounding of ``v``.
    """
    t = torch.tensor(value, dtype=torch.float64).to(dtype)
    if float(t) < value:
        t = torch.nextafter(t, torch.tensor(math.inf, dtype=dtype))
    return float(t)
