"""Occupancy as a classification: AP, ROC AUC, soft IoU and calibration of p(O).

These score p(O) as a probability that a cell is occupied, against the binary target
``t = target p(O) >= OCCUPIED_THRESHOLD`` (the image similarity's occupied class). Unlike the
MSE they do not reward hedging: the vacuous p = 0.5 has AUC 0.5, AP = the positive rate, and an
ECE of ``|0.5 - positive rate|`` (docs/metrics.md, "Occupancy as a classification").
:mod:`dpocc.metrics` puts :class:`OccupancyScores` in every metric set.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
from torchmetrics import Metric

from dpocc.grid_checks import OCCUPIED_THRESHOLD, _check_mask, _check_pair, _round_up, _threshold
from dpocc.threads import work_threads

__all__ = [
    "CALIBRATION_BINS",
    "HIGHER_IS_BETTER",
    "OCCUPANCY_NAMES",
    "OCCUPANCY_SCORES",
    "RANKING_THRESHOLDS",
    "OccupancyScores",
    "average_precision",
    "calibration_error",
    "occupied_cells",
    "roc_auc",
    "soft_iou",
]

RANKING_THRESHOLDS = 200
"""Equal-width thresholds ``linspace(0, 1, 200)`` of the binned AP and ROC AUC (torchmetrics'
``thresholds=200``): bounded memory and one pass over the cells, whatever their number."""
CALIBRATION_BINS = 10
"""Equal-width bins of p(O) for the ECE and the reliability diagram: ``[k/10, (k+1)/10)``,
the last one closed at 1."""

OCCUPANCY_SCORES = ("ap", "auc", "soft_iou", "ece")
"""The four scores of :class:`OccupancyScores`, in this order."""
OCCUPANCY_NAMES = (*OCCUPANCY_SCORES, *(f"dynamic_{s}" for s in OCCUPANCY_SCORES))
"""Result names of the occupancy scores on all cells, then on the target's dynamic cells
(``dynamic_ap``, ...): a second tuple beside :data:`METRIC_NAMES`, whose Table I they leave as
it is."""
HIGHER_IS_BETTER = {"ap": True, "auc": True, "soft_iou": True, "ece": False}


def occupied_cells(target: torch.Tensor, occupied: float = OCCUPIED_THRESHOLD) -> torch.Tensor:
    """The binary target of the occupancy scores: ``target >= occupied`` (bool, the target's
    shape), compared exactly as the image similarity does (threshold rounded up to the dtype)."""
    return target >= _round_up(_threshold(occupied, "occupied"), target.dtype)


def _thresholds(n: int, device: torch.device, dtype: torch.dtype) -> torch.Tensor:
    # torchmetrics' own thresholds (float32 linspace), cast exactly to the predictions' dtype
    return torch.linspace(0, 1, n, device=device).to(dtype)


def _count_at_most(edges: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    """``torch.searchsorted(edges, p, right=True)`` (int64, ``p``'s shape: how many of the
    ``n`` sorted ``edges``, about ``linspace(0, 1, n)``, are <= each ``p`` in [0, 1]), computed
    as ``floor(p (n - 1)) + 1`` and corrected by one where rounding put it off: a third of
    searchsorted's time on CPU."""
    n = edges.numel()
    k = (p * (n - 1)).floor_().long().add_(1).clamp_(0, n)
    up = (k < n) & (edges[k.clamp(max=n - 1)] <= p)  # one more edge at or below p
    down = (k > 0) & (edges[(k - 1).clamp(min=0)] > p)  # the last edge counted is above p
    return k + up.long() - down.long()


def _occupancy_sums(
    p: torch.Tensor,
    t: torch.Tensor,
    keep: torch.Tensor | None,
    group: torch.Tensor,
    n_groups: int,
    thresholds: int,
    bins: int,
) -> dict[str, torch.Tensor]:
    """Sufficient statistics of the occupancy scores per group of cells.

    Args:
        p: predicted p(O) (any shape), float; t: its binary target (bool, same shape);
        keep: cells to count (bool, same shape) or None for all; group: int64 group index of
            each cell, broadcastable to ``p``; n_groups: number of groups.

    Returns:
        ``hist`` ``(G, thresholds + 1, 2)`` int64: cells per (number of thresholds <= p, t);
        ``bin_count`` int64, ``bin_p`` float64 (sum of p), ``bin_t`` float64 (sum of t), each
        ``(G, bins)``; ``inter`` ``(G,)`` float64 sum of ``p * t``; ``union`` ``(G,)`` sum of
        ``p + t - p * t``.
    """
    g = torch.broadcast_to(group, p.shape)
    if keep is not None:  # the kept cells alone (the dynamic cells: a few percent)
        p, t, g = p[keep], t[keep], g[keep]
    p, t, g = p.reshape(-1), t.reshape(-1), g.reshape(-1)
    ti = t.long()
    lt = thresholds + 1
    # index k = number of thresholds <= p: p >= thresholds[i] exactly when i < k
    k = _count_at_most(_thresholds(thresholds, p.device, p.dtype), p)
    hist = torch.bincount((g * lt + k) * 2 + ti, minlength=n_groups * lt * 2)
    bcode = g * bins + (p * bins).long().clamp_(0, bins - 1)
    # bincount sums serially: the same bits at any thread count
    per_t = torch.bincount(bcode * 2 + ti, minlength=n_groups * bins * 2).view(n_groups, bins, 2)
    pf = p.to(torch.float64)
    bin_p = torch.bincount(bcode, weights=pf, minlength=n_groups * bins).view(n_groups, bins)
    bin_t = per_t[..., 1].to(torch.float64)
    inter = torch.bincount(g[t], weights=pf[t], minlength=n_groups)  # sum of p * t
    union = bin_p.sum(-1) + bin_t.sum(-1) - inter  # sum of p + t - p * t
    return {
        "hist": hist.view(n_groups, lt, 2),
        "bin_count": per_t.sum(-1),
        "bin_p": bin_p,
        "bin_t": bin_t,
        "inter": inter,
        "union": union,
    }


def _confmat(hist: torch.Tensor) -> torch.Tensor:
    """torchmetrics' binned state ``(L, 2, 2)`` ``[[tn, fp], [fn, tp]]`` per threshold from one
    group's ``hist`` ``(L + 1, 2)``: predicted positive at threshold i when k > i."""
    above = hist.flip(0).cumsum(0).flip(0)[1:]  # (L, 2): cells with k > i, per label
    total = hist.sum(0)
    fp, tp = above[:, 0], above[:, 1]
    return torch.stack(
        [torch.stack([total[0] - fp, fp], -1), torch.stack([total[1] - tp, tp], -1)], 1
    )


def _ranking_scores(hist: torch.Tensor) -> tuple[float, float]:
    """AP and ROC AUC of one group's ``hist`` by torchmetrics' binned computation; NaN where
    the target has no occupied cell (AP, AUC) or no other cell (AUC)."""
    from torchmetrics.functional.classification.auroc import _binary_auroc_compute
    from torchmetrics.functional.classification.average_precision import (
        _binary_average_precision_compute,
    )

    pos, neg = int(hist[:, 1].sum()), int(hist[:, 0].sum())
    if pos == 0:
        return math.nan, math.nan
    state = _confmat(hist.cpu())
    thr = torch.linspace(0, 1, hist.shape[0] - 1)
    ap = float(_binary_average_precision_compute(state, thr))
    auc = float(_binary_auroc_compute(state, thr)) if neg > 0 else math.nan
    return ap, auc


def _scores_of(s: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """The four scores ``(G,)`` float64 (NaN where undefined) from :func:`_occupancy_sums`."""
    g = s["inter"].shape[0]
    ranking = [_ranking_scores(s["hist"][i]) for i in range(g)]
    n = s["bin_count"].sum(-1).to(torch.float64).cpu()
    gap = (s["bin_p"] - s["bin_t"]).abs().sum(-1).cpu()
    union = s["union"].cpu()
    return {
        "ap": torch.tensor([a for a, _ in ranking], dtype=torch.float64),
        "auc": torch.tensor([b for _, b in ranking], dtype=torch.float64),
        "soft_iou": torch.where(union > 0, s["inter"].cpu() / union.clamp_min(1e-300), math.nan),
        "ece": torch.where(n > 0, gap / n.clamp_min(1.0), math.nan),
    }


def _grid_scores(
    target: Any,
    pred: Any,
    mask: Any,
    thresholds: int = RANKING_THRESHOLDS,
    bins: int = CALIBRATION_BINS,
) -> dict[str, torch.Tensor]:
    target, pred = _check_pair(target, pred)
    keep = None if mask is None else _check_mask(mask, target.shape)
    lead = target.shape[:-2]
    g = int(np.prod(lead)) if lead else 1
    group = (
        torch.arange(g, device=target.device).view(*lead, 1, 1)
        if lead
        else torch.zeros((1, 1), dtype=torch.int64, device=target.device)
    )
    with torch.no_grad():
        s = _occupancy_sums(
            pred.detach(), occupied_cells(target.detach()), keep, group, g, thresholds, bins
        )
    return {k: v.reshape(lead) for k, v in _scores_of(s).items()}


def average_precision(
    target: torch.Tensor,
    pred: torch.Tensor,
    mask: torch.Tensor | None = None,
    *,
    thresholds: int = RANKING_THRESHOLDS,
) -> torch.Tensor:
    """Average precision of p(O) against the occupied target cells, per grid.

    torchmetrics' binned ``binary_average_precision`` (``thresholds`` equal-width thresholds in
    [0, 1]) of ``pred`` against ``target >= OCCUPIED_THRESHOLD``, over all cells or over the
    ``mask``'s cells. Higher is better; a constant prediction scores the positive rate.

    Args:
        target, pred: p(O) grids ``(..., H, W)`` in [0, 1]; mask: optional binary
            ``(..., H, W)`` (e.g. the target's dynamic cells).

    Returns:
        ``(...)`` float64 in [0, 1]; NaN where no counted cell is occupied.
    """
    return _grid_scores(target, pred, mask, thresholds)["ap"]


def roc_auc(
    target: torch.Tensor,
    pred: torch.Tensor,
    mask: torch.Tensor | None = None,
    *,
    thresholds: int = RANKING_THRESHOLDS,
) -> torch.Tensor:
    """Area under the ROC curve of p(O) against the occupied target cells, per grid
    (torchmetrics' binned ``binary_auroc``; arguments as :func:`average_precision`).

    Returns:
        ``(...)`` float64 in [0, 1], 0.5 for an uninformative prediction; NaN where the counted
        cells are all occupied or all not.
    """
    return _grid_scores(target, pred, mask, thresholds)["auc"]


def soft_iou(
    target: torch.Tensor, pred: torch.Tensor, mask: torch.Tensor | None = None
) -> torch.Tensor:
    """Soft IoU ``sum(p t) / sum(p + t - p t)`` over the (masked) cells of each grid, ``t`` the
    binary occupied target (``target >= OCCUPIED_THRESHOLD``), ``p`` the predicted p(O).

    Returns:
        ``(...)`` float64 in [0, 1], higher is better; NaN where the denominator is 0.
    """
    return _grid_scores(target, pred, mask)["soft_iou"]


def calibration_error(
    target: torch.Tensor,
    pred: torch.Tensor,
    mask: torch.Tensor | None = None,
    *,
    bins: int = CALIBRATION_BINS,
) -> torch.Tensor:
    """Expected calibration error of p(O), per grid: cells in ``bins`` equal-width bins of p,
    ``sum over bins of n_b / n * |mean p in b - occupied fraction in b|`` (count-weighted),
    against the binary target ``target >= OCCUPIED_THRESHOLD``.

    Returns:
        ``(...)`` float64 in [0, 1] (probability units), lower is better; NaN without cells.
    """
    return _grid_scores(target, pred, mask, bins=bins)["ece"]


class OccupancyScores(Metric):
    """AP, ROC AUC, soft IoU and ECE of p(O) per predicted step, pooled over every cell of a
    step's frames (all cells, or with ``dynamic=True`` the target's dynamic cells).

    States (summed across batches and processes), per step: the binned ranking histogram
    ``hist`` ``(T, thresholds + 1, 2)`` int64 (torchmetrics' binned confusion matrices are its
    suffix sums), the calibration bins ``bin_count`` int64, ``bin_p``, ``bin_t`` float64
    ``(T, bins)``, the soft-IoU sums ``inter``, ``union`` ``(T,)`` float64 and ``frames`` ``(T,)``
    (frames with at least one counted cell). Memory is bounded by T * thresholds, whatever the
    number of cells. ``compute()`` gives, per score, its per-step values over the pooled cells,
    their mean and SE over the steps (Table I's convention) and ``pooled``, the score over all
    steps' cells together. These are not means over windows: ``per_step_se`` and ``window_se``
    are NaN (docs/metrics.md).
    """

    is_differentiable = False
    higher_is_better = None
    full_state_update = False

    def __init__(
        self,
        horizon: int,
        *,
        dynamic: bool = False,
        thresholds: int = RANKING_THRESHOLDS,
        bins: int = CALIBRATION_BINS,
        **kwargs: Any,
    ) -> None:
        super().__init__(**kwargs)
        if isinstance(horizon, bool) or not isinstance(horizon, int | np.integer) or horizon < 1:
            raise ValueError(f"horizon must be a positive int (predicted steps T), got {horizon!r}")
        for name, v in (("thresholds", thresholds), ("bins", bins)):
            if isinstance(v, bool) or not isinstance(v, int) or v < 2:
                raise ValueError(f"{name} must be an int >= 2, got {v!r}")
        self.horizon, self.dynamic = int(horizon), bool(dynamic)
        self.thresholds, self.bins = thresholds, bins
        t = self.horizon
        self.add_state("hist", torch.zeros(t, thresholds + 1, 2, dtype=torch.int64), "sum")
        self.add_state("bin_count", torch.zeros(t, bins, dtype=torch.int64), "sum")
        self.add_state("bin_p", torch.zeros(t, bins, dtype=torch.float64), "sum")
        self.add_state("bin_t", torch.zeros(t, bins, dtype=torch.float64), "sum")
        self.add_state("inter", torch.zeros(t, dtype=torch.float64), "sum")
        self.add_state("union", torch.zeros(t, dtype=torch.float64), "sum")
        self.add_state("frames", torch.zeros(t, dtype=torch.int64), "sum")

    def update(
        self, target: torch.Tensor, pred: torch.Tensor, mask: torch.Tensor | None = None
    ) -> None:
        """Add a batch: ``target``, ``pred`` p(O) ``(B, T, H, W)`` in [0, 1]; ``mask`` the
        binary dynamic mask ``(B, T, H, W)``, needed with ``dynamic=True`` (only then)."""
        name = type(self).__name__
        target, pred = _check_pair(target, pred)
        if target.ndim != 4 or target.shape[1] != self.horizon:
            raise ValueError(
                f"{name}.update: expected (B, T = {self.horizon}, H, W), got {tuple(target.shape)}"
            )
        if self.dynamic:
            if mask is None:
                raise ValueError(f"{name}(dynamic=True).update needs the dynamic mask (B, T, H, W)")
            keep = _check_mask(mask, target.shape)
        elif mask is not None:
            raise ValueError(f"{name}.update takes no mask, got one of shape {tuple(mask.shape)}")
        else:
            keep = None
        with torch.no_grad(), work_threads("occupancy_scores", target.device) as steps:
            with steps.step(target.numel()):
                step = torch.arange(self.horizon, device=target.device).view(1, -1, 1, 1)
                s = _occupancy_sums(
                    pred.detach(),
                    occupied_cells(target.detach()),
                    keep,
                    step,
                    self.horizon,
                    self.thresholds,
                    self.bins,
                )
                for key, v in s.items():
                    state = getattr(self, key)
                    state += v.to(state.device)
                frames = torch.ones(target.shape[:2], dtype=torch.bool, device=target.device)
                if keep is not None:
                    frames = keep.flatten(2).any(-1)
                self.frames += frames.sum(0).to(self.frames.device)

    def _sums(self, pooled: bool) -> dict[str, torch.Tensor]:
        keys = ("hist", "bin_count", "bin_p", "bin_t", "inter", "union")
        return {
            k: getattr(self, k).sum(0, keepdim=True) if pooled else getattr(self, k) for k in keys
        }

    def reliability(self) -> dict[str, list[float]]:
        """The reliability diagram over all steps: per bin of predicted p(O) (``edges``,
        ``bins + 1``), its cell count, mean p(O) and observed occupied fraction (NaN when
        empty)."""
        n = self.bin_count.sum(0).to(torch.float64).cpu()
        p, t = self.bin_p.sum(0).cpu(), self.bin_t.sum(0).cpu()
        nan = torch.full_like(n, math.nan)
        return {
            "edges": [k / self.bins for k in range(self.bins + 1)],
            "count": [int(c) for c in n.tolist()],
            "mean_pred": torch.where(n > 0, p / n.clamp_min(1), nan).tolist(),
            "observed": torch.where(n > 0, t / n.clamp_min(1), nan).tolist(),
        }

    def compute(self) -> dict[str, dict[str, Any]]:
        """Per score (:data:`OCCUPANCY_SCORES`): ``per_step`` ``(T,)`` float64 over the pooled
        cells of each step (NaN where undefined), ``mean`` and ``se`` over the defined steps
        (``std(ddof=1) / sqrt(k)``), ``pooled`` over every step's cells, ``per_step_se`` and
        ``window_se`` NaN (not means over windows), ``count`` ``(T,)`` frames counted."""
        per = _scores_of(self._sums(False))
        pooled = _scores_of(self._sums(True))
        out = {}
        for name in OCCUPANCY_SCORES:
            v = per[name]
            d = v[~torch.isnan(v)]
            k = d.numel()
            out[name] = {
                "per_step": v,
                "per_step_se": torch.full_like(v, math.nan),
                "mean": d.mean() if k else v.new_tensor(math.nan),
                "se": d.std(correction=1) / math.sqrt(k) if k > 1 else v.new_tensor(math.nan),
                "window_se": v.new_tensor(math.nan),
                "pooled": pooled[name][0],
                "count": self.frames.clone(),
            }
        return out
