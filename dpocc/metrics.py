"""Evaluation metrics on occupancy probability grids (docs/decisions.md, "Metrics").

Every metric compares a target and a predicted p(O) grid (pignistic probability, unitless, in
[0, 1]; paper, eq. 2) and reduces over the last two dims ``(H, W)``, keeping every leading
dim. Functional forms take any ``(..., H, W)``; the :class:`torchmetrics.Metric` classes take
``(B, T, H, W)`` batches with ``T == horizon`` and report per predicted step.

- :func:`occupancy_mse`: mean over all cells of ``(target - pred)^2``.
- :func:`dynamic_mse`: the same after multiplying both grids by the target's binary dynamic
  mask, still averaged over all cells (the paper's dynamic MSE).
- :func:`dynamic_cell_mse`: the squared error averaged over the mask's cells only; NaN where the
  mask is empty (our addition).
- :func:`image_similarity`: the IS of Birk and Carpin on grids discretized into occupied /
  occluded / free; lower is better. Exact, batched, no loop over cells or frames; see
  :func:`image_similarity` and ``docs/metrics.md`` for the algorithm.
- AP, ROC AUC, soft IoU and the calibration error of p(O) as an occupancy classifier:
  :mod:`dpocc.occupancy_scores` (re-exported here), in every :func:`metric_set`. The input checks
  and thresholds that both share: :mod:`dpocc.grid_checks`.

The classes accumulate float64 sums, sums of squares and counts per step (``dist_reduce_fx=
"sum"``, so they are correct over many batches and under DDP). ``compute()`` returns per-step
means and standard errors over samples, and the mean and standard error over the per-step means
(the paper's Table I convention, "mean +- standard error over the 15 steps").
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import Any, ClassVar

import numpy as np
import torch
from torchmetrics import Metric

from dpocc import evidential
from dpocc.grid_checks import (
    FREE_THRESHOLD,
    OCCUPIED_THRESHOLD,
    _check_mask,
    _check_pair,
    _round_up,
    _threshold,
    _unit_interval,
)
from dpocc.occupancy_scores import (
    OCCUPANCY_NAMES,
    OCCUPANCY_SCORES,
    OccupancyScores,
    average_precision,
    calibration_error,
    roc_auc,
    soft_iou,
)
from dpocc.threads import work_threads

__all__ = [
    "CLASS_NAMES",
    "FREE_THRESHOLD",
    "METRIC_NAMES",
    "OCCUPANCY_NAMES",
    "OCCUPANCY_SCORES",
    "OCCUPIED_THRESHOLD",
    "DynamicCellMSE",
    "DynamicMSE",
    "ImageSimilarity",
    "OccupancyMSE",
    "OccupancyScores",
    "average_precision",
    "calibration_error",
    "dynamic_cell_mse",
    "dynamic_mse",
    "image_similarity",
    "metric_results",
    "metric_set",
    "occupancy_mse",
    "roc_auc",
    "score_batch",
    "soft_iou",
    "window_values",
]

CLASS_NAMES = ("occupied", "occluded", "free")
"""Order of the per-class IS terms returned with ``return_terms=True``."""

# IS working set: _BYTES_PER_PAIR * H * W bytes per grid pair of a chunk (int16 distance
# transforms and class indicators 24, codes 4, labels 3, comparisons 4, offsets 8, rounded up).
# On a CPU the chunk should stay near the caches, where the in-place passes run several times
# faster than from main memory; 11 MB gives 16 pairs of 128 x 128, the fastest chunk measured
# with benchmarks/bench_metrics.py --chunk on 2 cores. On a GPU bigger chunks only save kernel
# launches.
_BYTES_PER_PAIR = 44
_CHUNK_BYTES = {"cpu": 11 << 20, "cuda": 256 << 20}


def _squared_error_sum(
    target: torch.Tensor, pred: torch.Tensor, mask: torch.Tensor | None = None
) -> torch.Tensor:
    """Sum over (H, W) of ``(target - pred)^2``, only over ``mask`` when given; float64.

    The difference is taken in the inputs' precision (relative error below 1e-7 for float32)
    and the squares are summed in float64, along W, then along H: one sum over both dims of a
    single large float32 grid splits its cells among the threads, so its last bit depended on
    the thread count; the two sums give the same bits at any count (tested).
    """
    if target.dtype not in (torch.float32, torch.float64):
        target, pred = target.float(), pred.float()  # exact for float16 / bfloat16
    d = target - pred
    if mask is not None:
        d.masked_fill_(~mask, 0.0)
    d.square_()
    return d.sum(dim=-1, dtype=torch.float64).sum(dim=-1)


# Each squared-error metric is one timed step of its own work_threads kind (its cells the work).
def _mse_values(target: torch.Tensor, pred: torch.Tensor) -> torch.Tensor:
    h, w = target.shape[-2:]
    with work_threads("mse", target.device) as steps, steps.step(target.numel()):
        return _squared_error_sum(target, pred) / (h * w)


def _dynamic_mse_values(target: torch.Tensor, pred: torch.Tensor, m: torch.Tensor) -> torch.Tensor:
    h, w = target.shape[-2:]
    with work_threads("dynamic_mse", target.device) as steps, steps.step(target.numel()):
        return _squared_error_sum(target, pred, m) / (h * w)


def _dynamic_cell_mse_values(
    target: torch.Tensor, pred: torch.Tensor, m: torch.Tensor
) -> torch.Tensor:
    with work_threads("dynamic_cell_mse", target.device) as steps, steps.step(target.numel()):
        total = _squared_error_sum(target, pred, m)
        count = torch.count_nonzero(m, dim=(-2, -1)).to(torch.float64)
        return torch.where(count > 0, total / count.clamp_min(1.0), math.nan)


def occupancy_mse(target: torch.Tensor, pred: torch.Tensor) -> torch.Tensor:
    """Mean squared error per grid (paper, V-B).

    Args:
        target, pred: p(O) grids ``(..., H, W)`` in [0, 1].

    Returns:
        ``(...)`` float64: mean over the ``H * W`` cells of ``(target - pred)^2``.
    """
    target, pred = _check_pair(target, pred)
    return _mse_values(target, pred)


def dynamic_mse(target: torch.Tensor, pred: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Dynamic MSE as in the paper: both grids multiplied by the target's dynamic mask.

    ``mean over all H * W cells of (mask * target - mask * pred)^2``; cells outside the mask
    contribute zeros. The paper's values show that the mean runs over all cells
    (docs/decisions.md, "Metrics").

    Args:
        target, pred: p(O) grids ``(..., H, W)`` in [0, 1].
        mask: the target's binary dynamic mask ``(..., H, W)`` (bool, or numbers in {0, 1}).

    Returns:
        ``(...)`` float64.
    """
    target, pred = _check_pair(target, pred)
    return _dynamic_mse_values(target, pred, _check_mask(mask, target.shape))


def dynamic_cell_mse(target: torch.Tensor, pred: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Squared error averaged over the dynamic mask's cells only (our addition).

    Args:
        target, pred: p(O) grids ``(..., H, W)`` in [0, 1].
        mask: binary dynamic mask ``(..., H, W)``.

    Returns:
        ``(...)`` float64; NaN where the mask has no cell.
    """
    target, pred = _check_pair(target, pred)
    return _dynamic_cell_mse_values(target, pred, _check_mask(mask, target.shape))


# --------------------------------------------------------------------- image similarity


def _threshold_bits(value: float, dtype: torch.dtype) -> tuple[torch.dtype, int]:
    """A threshold as (integer dtype, bit pattern) for comparing float bits as integers.

    For every ``x`` of float ``dtype`` that is >= 0 or -0.0 (validated p(O) values),
    ``x.view(int_dtype) >= bits`` equals the exact ``x >= value``: the bit patterns of
    non-negative floats are ordered like their values, -0.0 is the most negative integer, and
    the threshold is first rounded up to ``dtype``. Integer comparisons are faster than float
    ones on CPU.
    """
    int_dtype = {torch.float32: torch.int32, torch.float64: torch.int64}[dtype]
    if value <= 0.0:
        return int_dtype, torch.iinfo(int_dtype).min  # every p >= 0, -0.0 included
    rounded = torch.tensor(_round_up(value, dtype), dtype=dtype)
    return int_dtype, int(rounded.view(int_dtype).item())


def _scan_steps(
    x: torch.Tensor, dim: int, reverse: bool
) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """The in-place steps ``dst.clamp_max_(src)`` of a cumulative minimum of ``x`` along
    ``dim`` (reversed: suffix minimum), as views into ``x``.

    A two-level scan: the length ``L = G * B`` is split into G blocks of B; a running minimum
    inside all blocks at once (B - 1 steps), then across the block ends (G - 1 steps), then one
    step that folds each block's predecessor into it. About ``2 sqrt(L)`` elementwise calls,
    each vectorized over every other dim; the result is exactly the sequential scan's.
    """
    length = x.shape[dim]
    g = max(d for d in range(1, math.isqrt(length) + 1) if length % d == 0)
    b = length // g  # b >= g: blocks at least as long as their count
    v = x.unflatten(dim, (g, b))
    pre = (slice(None),) * dim
    every = slice(None)
    steps = []
    if not reverse:
        steps += [(v[(*pre, every, j)], v[(*pre, every, j - 1)]) for j in range(1, b)]
        steps += [(v[(*pre, k, b - 1)], v[(*pre, k - 1, b - 1)]) for k in range(1, g)]
        if g > 1 and b > 1:
            dst = v[(*pre, slice(1, g), slice(0, b - 1))]
            steps.append((dst, v[(*pre, slice(0, g - 1), slice(b - 1, b))]))
    else:
        steps += [(v[(*pre, every, j)], v[(*pre, every, j + 1)]) for j in range(b - 2, -1, -1)]
        steps += [(v[(*pre, k, 0)], v[(*pre, k + 1, 0)]) for k in range(g - 2, -1, -1)]
        if g > 1 and b > 1:
            dst = v[(*pre, slice(0, g - 1), slice(1, b))]
            steps.append((dst, v[(*pre, slice(1, g), slice(0, 1))]))
    return steps


def _halving_steps(
    x: torch.Tensor, dim: int, levels: int
) -> tuple[list[tuple[torch.Tensor, torch.Tensor]], torch.Tensor]:
    """Steps ``dst.add_(src)`` that sum ``x`` over ``dim`` pairwise in place, ``levels`` times,
    and the view holding the partial sums afterwards."""
    rows = x.shape[dim]
    steps = []
    while levels > 0 and rows > 1:
        half = rows // 2
        steps.append((x.narrow(dim, 0, half), x.narrow(dim, rows - half, half)))
        rows -= half
        levels -= 1
    return steps, x.narrow(dim, 0, rows)


class _ISWorkspace:
    """Buffers and precomputed views that compute the IS terms of ``n`` grid pairs ``(H, W)``.

    Layout: the 6 distance transforms of each pair (2 grids x 3 classes) are stacked in one
    integer tensor ``x (2, H, W, 3 * n)`` whose last dim is contiguous, so each scan step is
    one vectorized call over every pair and class. All passes work in place.
    """

    def __init__(self, n: int, h: int, w: int, device: torch.device) -> None:
        self.n, self.h, self.w = n, h, w
        hw = h * w
        # Start value of cell (i, j) for class c: g + (C - i - j) with C = H + W - 2, where
        # g = 0 on the class's cells and g = inf_c = 2**(k + c) >= H + W - 1 elsewhere (above
        # every distance on the grid, at most H + W - 2). C - i - j < 2**k sits below the class
        # bits, so each class's start values are one bitwise AND of an encoded label.
        self.k = max(0, math.ceil(math.log2(max(1, h + w - 1))))
        top = 2 ** (self.k + 2) + 2 * (h + w)  # largest value during the scans
        self.dtype = dt = torch.int16 if top < 2**15 else torch.int32
        imax = torch.iinfo(dt).max
        self.compare: dict[torch.dtype, torch.Tensor] = {}  # (n, H, W) per bits dtype
        self.labels = torch.empty((2, n, h, w), dtype=torch.uint8, device=device)
        self.above = torch.empty((n, h, w), dtype=torch.uint8, device=device)
        self.codes = torch.empty((2, h, w, n), dtype=dt, device=device)
        # Plane 0: the distance transforms x; plane 1: the class-cell indicators.
        self.planes = torch.empty((2, 2, hw, 3 * n), dtype=dt, device=device)
        self.x = self.planes[0].view(2, h, w, 3 * n)
        self.dist, self.own = self.planes[0], self.planes[1]
        i = torch.arange(h, device=device, dtype=dt).view(1, h, 1, 1)
        j = torch.arange(w, device=device, dtype=dt).view(1, 1, w, 1)
        c = h + w - 2
        # Broadcast operands are materialized along the trailing dims so that every in-place
        # pass runs over long contiguous rows.
        self.code_base = ((3 << self.k) + c - i - j).expand(1, h, w, n).contiguous()
        self.twice_i = 2 * i
        self.twice_j = (2 * j).expand(1, 1, w, 3 * n).contiguous()
        self.final_offset = (i + j + c).expand(1, h, w, 3 * n).contiguous()
        low = 2**self.k - 1
        self.class_masks = [(1 << (self.k + c)) | low for c in range(3)]
        self.classes = [self.x.view(2, h, w, 3, n)[:, :, :, c] for c in range(3)]
        self.scan_h_fwd = _scan_steps(self.x, 1, reverse=False)
        self.scan_h_bwd = _scan_steps(self.x, 1, reverse=True)
        self.scan_w_fwd = _scan_steps(self.x, 2, reverse=False)
        self.scan_w_bwd = _scan_steps(self.x, 2, reverse=True)
        # Partial sums stay <= imax: distances <= H + W - 2 where the other grid has the
        # class (columns where it lacks the class may wrap around but are replaced by H + W),
        # indicators <= 1. Both planes are halved together.
        levels = (imax // max(1, h + w - 2)).bit_length() - 1
        self.sum_steps, self.sum_rest = _halving_steps(self.planes, 2, levels)

    def run(
        self,
        target: torch.Tensor,
        pred: torch.Tensor,
        occupied: tuple[torch.dtype, int],
        free: tuple[torch.dtype, int],
    ) -> torch.Tensor:
        """Per-class IS terms ``(n, 3)`` float64 of ``target``, ``pred`` ``(n, H, W)``.

        ``occupied`` and ``free`` are thresholds as (integer dtype, bit pattern): see
        :func:`_threshold_bits`.
        """
        n, h, w = self.n, self.h, self.w
        # 1. Discretize: f = (p >= free), o = (p >= occupied), o implies f. The code
        #    3 + 2 f + o has bit c set where the cell is NOT of class c (CLASS_NAMES order):
        #    free 0b011, occluded 0b101, occupied 0b110. The comparisons run on the float
        #    bits as integers with an integer result (the fastest CPU kernels); the code is
        #    transposed to pairs-last as uint8, the cheapest element to move.
        bits_dtype = free[0]
        compare = self.compare.get(bits_dtype)
        if compare is None:
            compare = self.compare[bits_dtype] = target.new_empty((n, h, w), dtype=bits_dtype)
        labels, above = self.labels, self.above
        for grid, values in enumerate((target, pred)):
            bits = values.view(bits_dtype)
            torch.ge(bits, free[1], out=compare)
            labels[grid].copy_(compare)
            torch.ge(bits, occupied[1], out=compare)
            above.copy_(compare)
            torch.add(above, labels[grid], alpha=2, out=labels[grid])  # 2 f + o
        codes = self.codes
        codes.copy_(labels.permute(0, 2, 3, 1))  # (2, H, W, n)
        torch.add(self.code_base, codes, alpha=2**self.k, out=codes)

        # 2. Start values of class c: g + (C - i - j), g = 0 on the class's cells, else inf_c.
        for xc, keep in zip(self.classes, self.class_masks, strict=True):
            torch.bitwise_and(codes, keep, out=xc)

        # 3. Exact L1 distance transform, separable: along H, then along W on the result.
        #    One pass f(i) = min_k g(k) + |i - k|
        #                  = min(i + cummin_{k<=i}(g(k) - k), -i + cummin_{k>=i}(g(k) + k))
        #    runs as a forward scan of g - i, then (+2i) a backward scan. Terms constant along
        #    the scanned axis change no minimum: the -j and C of the start values ride through
        #    the H pass, and the +i left by it through the W pass.
        x = self.x
        for dst, src in self.scan_h_fwd:
            dst.clamp_max_(src)
        x.add_(self.twice_i)
        for dst, src in self.scan_h_bwd:
            dst.clamp_max_(src)
        for dst, src in self.scan_w_fwd:  # x = f_H + i - j + C
            dst.clamp_max_(src)
        x.add_(self.twice_j)
        for dst, src in self.scan_w_bwd:
            dst.clamp_max_(src)
        x.sub_(self.final_offset)  # x[grid, i, j, (class, pair)]: distance to the class

        # 4. Class cells are where the distance is 0. Sum the other grid's distances over
        #    each grid's class cells, and count the cells, with exact integer halvings.
        dist, own = self.dist, self.own
        torch.eq(dist, 0, out=own)
        dist[1].mul_(own[0])  # target's class cells: distances to the prediction's
        dist[0].mul_(own[1])
        for dst, src in self.sum_steps:
            dst.add_(src)
        totals = self.sum_rest.sum(dim=2, dtype=torch.int64).view(2, 2, 3, n)
        sums, counts = totals[0].flip(0), totals[1]  # (direction / grid, class, n)
        d = sums.to(torch.float64) / counts.clamp_min(1).to(torch.float64)
        absent = (counts == 0).any(dim=0, keepdim=True)  # in either grid
        d = torch.where(absent, float(h + w), d)
        return d.sum(dim=0).T  # (n, class): d(t, p) + d(p, t)


def _check_thresholds(occupied: Any, free: Any) -> tuple[float, float]:
    occupied = _threshold(occupied, "occupied")
    free = _threshold(free, "free")
    if free > occupied:
        raise ValueError(f"free must not exceed occupied, got free={free} > occupied={occupied}")
    return occupied, free


def _check_chunk(chunk: Any) -> int | None:
    if chunk is not None and (isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1):
        raise ValueError(f"chunk must be a positive int or None, got {chunk!r}")
    return chunk


def _is_terms(
    target: torch.Tensor,
    pred: torch.Tensor,
    occupied: float,
    free: float,
    chunk: int | None,
    check_values: bool,
) -> torch.Tensor:
    """Per-class IS terms ``(..., 3)`` float64 of grids ``(..., H, W)`` of equal shape.

    With ``check_values`` the values are checked chunk by chunk, while the chunk is in cache
    (a failure re-checks the whole input for an error message with its global index).
    """
    *lead, h, w = target.shape
    t = target.detach().reshape(-1, h, w)
    p = pred.detach().reshape(-1, h, w)
    dtype = torch.promote_types(t.dtype, p.dtype)
    if dtype not in (torch.float32, torch.float64):
        dtype = torch.float32  # exact for float16 / bfloat16
    t, p = t.to(dtype), p.to(dtype)
    occ_thr, free_thr = _threshold_bits(occupied, dtype), _threshold_bits(free, dtype)
    n = t.shape[0]
    if chunk is None:
        budget = _CHUNK_BYTES.get(t.device.type, _CHUNK_BYTES["cuda"])
        chunk = max(1, budget // (_BYTES_PER_PAIR * h * w))
    terms = torch.empty((n, 3), dtype=torch.float64, device=t.device)
    if n > 0:
        pieces = -(-n // chunk)
        size = -(-n // pieces)  # near-equal chunks: at most two workspace sizes
        spaces: dict[int, _ISWorkspace] = {}
        # Each chunk is one timed step (its cells the work) of the kind's thread tuner: on a
        # busy CPU the many small in-place scans run several times faster on one thread.
        with work_threads("image_similarity", t.device) as steps:
            for start in range(0, n, size):
                stop = min(n, start + size)
                tc, pc = t[start:stop], p[start:stop]
                ws = spaces.get(stop - start)
                if ws is None:
                    ws = spaces[stop - start] = _ISWorkspace(stop - start, h, w, t.device)
                with steps.step((stop - start) * h * w):
                    if check_values and not (_unit_interval(tc) and _unit_interval(pc)):
                        _check_pair(target, pred)  # raises, naming the first bad element
                    terms[start:stop] = ws.run(tc, pc, occ_thr, free_thr)
    return terms.reshape(*lead, 3)


def image_similarity(
    target: torch.Tensor,
    pred: torch.Tensor,
    *,
    occupied: float = OCCUPIED_THRESHOLD,
    free: float = FREE_THRESHOLD,
    return_terms: bool = False,
    chunk: int | None = None,
) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
    """Image similarity (Birk and Carpin 2006) as the paper computes it; lower is better.

    Each grid is discretized: occupied where ``p >= occupied``, else occluded where
    ``p >= free``, else free. For each class c, ``d(a, b)`` is the mean over the cells of class
    c in ``a`` of the city-block (L1, 4-neighbour) distance, in cells, to the nearest cell of
    class c in ``b``; if ``a`` or ``b`` (or both) has no cell of class c, ``d(a, b) = H + W``.
    ``IS = sum over classes of d(target, pred) + d(pred, target)``. This is the definition of
    the implementation the paper cites (docs/decisions.md, "Image similarity").

    Computed with exact integer distance transforms (no approximation, no loop over cells or
    frames), by the same code on CPU and CUDA; ``docs/metrics.md`` explains the algorithm.

    Args:
        target, pred: p(O) grids ``(..., H, W)`` in [0, 1].
        occupied, free: discretization thresholds, ``0 <= free <= occupied <= 1``.
        return_terms: also return the per-class terms ``d(t, p) + d(p, t)``.
        chunk: grid pairs per vectorized batch; by default sized to the device (see
            ``_CHUNK_BYTES``). Only the speed depends on it.

    Returns:
        IS ``(...)`` float64, in cells; with ``return_terms`` also the terms ``(..., 3)``
        float64, ordered (occupied, occluded, free) as :data:`CLASS_NAMES`.
    """
    target, pred = _check_pair(target, pred, values=False)  # values: chunk by chunk
    occupied, free = _check_thresholds(occupied, free)
    terms = _is_terms(target, pred, occupied, free, _check_chunk(chunk), check_values=True)
    value = terms.sum(dim=-1)
    return (value, terms) if return_terms else value


# ------------------------------------------------------------------------ metric classes


class _PerStepMetric(Metric):
    """Accumulates one float64 value per sample and predicted step.

    States (all summed across processes): ``total`` (T,), ``total_sq`` (T,), ``count`` (T,)
    int64, and per window (sample) its mean over the steps: ``window_total``,
    ``window_total_sq``, ``window_count``. Subclasses implement :meth:`_frame_values` returning
    ``(B, T)`` float64; NaN values (e.g. an empty mask) are left out of their step's count and of
    their window's mean.

    With ``record_windows=True`` every update also keeps its ``(B, T)`` float64 values on the
    CPU, in update order, outside the torchmetrics states: :meth:`compute` and :meth:`reset`
    leave them, :meth:`windows` returns them and :meth:`clear_windows` drops them. They are not
    gathered across processes (a single-process evaluation records every window; the paired
    statistics of :mod:`dpocc.paired` read them).
    """

    is_differentiable = False
    higher_is_better = False
    full_state_update = False
    needs_mask: ClassVar[bool] = False
    checks_values_first: ClassVar[bool] = True  # False: _frame_values checks the values

    def __init__(self, horizon: int, *, record_windows: bool = False, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        if isinstance(horizon, bool) or not isinstance(horizon, int | np.integer) or horizon < 1:
            raise ValueError(f"horizon must be a positive int (predicted steps T), got {horizon!r}")
        self.horizon = int(horizon)
        self.record_windows = bool(record_windows)
        self._recorded: list[torch.Tensor] = []
        zeros = torch.zeros(self.horizon, dtype=torch.float64)
        self.add_state("total", default=zeros.clone(), dist_reduce_fx="sum")
        self.add_state("total_sq", default=zeros.clone(), dist_reduce_fx="sum")
        self.add_state(
            "count", default=torch.zeros(self.horizon, dtype=torch.int64), dist_reduce_fx="sum"
        )
        scalar = torch.zeros((), dtype=torch.float64)
        self.add_state("window_total", default=scalar.clone(), dist_reduce_fx="sum")
        self.add_state("window_total_sq", default=scalar.clone(), dist_reduce_fx="sum")
        self.add_state("window_count", default=scalar.clone(), dist_reduce_fx="sum")

    def update(
        self, target: torch.Tensor, pred: torch.Tensor, mask: torch.Tensor | None = None
    ) -> None:
        """Add a batch: ``target``, ``pred`` p(O) ``(B, T, H, W)``; ``mask`` ``(B, T, H, W)``
        binary for the dynamic metrics (and only for them)."""
        name = type(self).__name__
        for arg, x in (("target", target), ("pred", pred)):
            if isinstance(x, torch.Tensor) and x.ndim != 4:
                raise ValueError(
                    f"{name}.update: {arg} must be (B, T, H, W), got shape {tuple(x.shape)}"
                )
        target, pred = _check_pair(target, pred, values=self.checks_values_first)
        if target.shape[1] != self.horizon:
            raise ValueError(
                f"{name}.update: expected T = horizon = {self.horizon} steps, got "
                f"T = {target.shape[1]} (shape {tuple(target.shape)})"
            )
        if self.needs_mask:
            if mask is None:
                raise ValueError(f"{name}.update needs the dynamic mask (B, T, H, W)")
            mask = _check_mask(mask, target.shape)
        elif mask is not None:
            raise ValueError(f"{name}.update takes no mask, got one of shape {tuple(mask.shape)}")
        with torch.no_grad():
            values = self._frame_values(target.detach(), pred.detach(), mask)
            values = values.to(device=self.total.device, dtype=torch.float64)
            if self.record_windows:
                self._recorded.append(values.detach().cpu().clone())
            ok = ~torch.isnan(values)
            v = torch.where(ok, values, 0.0)
            self.total += v.sum(dim=0)
            self.total_sq += (v * v).sum(dim=0)
            self.count += ok.sum(dim=0)
            steps = ok.sum(dim=1)
            window = v.sum(dim=1) / steps.clamp_min(1)  # each window's mean over its steps
            has = steps > 0
            self.window_total += window[has].sum()
            self.window_total_sq += (window[has] ** 2).sum()
            self.window_count += has.sum()

    def windows(self) -> np.ndarray:
        """The recorded values, one row per window in update order: ``(N, T)`` float64 (in
        the metric's unit), NaN where the metric is undefined (an empty mask); ``(0, T)``
        before any update. Needs ``record_windows=True``."""
        if not self.record_windows:
            raise RuntimeError(f"{type(self).__name__} was built without record_windows=True")
        if not self._recorded:
            return np.zeros((0, self.horizon), dtype=np.float64)
        return torch.cat(self._recorded).numpy().astype(np.float64, copy=False)

    def clear_windows(self) -> None:
        """Drop the recorded per-window values."""
        self._recorded = []

    def _wrap_compute(self, compute: Callable[[], dict[str, torch.Tensor]]) -> Callable:
        # torchmetrics squeezes one-element results to 0-d; keep per-step entries (T,) even
        # for horizon 1 so that callers can always iterate over the steps.
        wrapped = super()._wrap_compute(compute)

        @functools.wraps(compute)
        def per_step_shaped(*args: Any, **kwargs: Any) -> dict[str, torch.Tensor]:
            out = dict(wrapped(*args, **kwargs))
            for key in ("per_step", "per_step_se", "count"):
                out[key] = out[key].reshape(self.horizon)
            return out

        return per_step_shaped

    def compute(self) -> dict[str, torch.Tensor]:
        """Per-step and overall statistics (float64 tensors).

        Returns:
            ``per_step`` (T,): mean over samples; ``per_step_se`` (T,): standard error over
            samples, ``std(ddof=1) / sqrt(n)`` (NaN with fewer than 2 samples); ``mean``: mean
            of the per-step means; ``se``: standard error over the per-step means (Table I
            convention); ``count`` (T,) int64; ``window_se``: the standard error over
            samples of each sample's mean over the steps, the sampling uncertainty of ``mean``
            (``se`` measures how the metric varies with the horizon and does not shrink with
            more samples). Steps without samples are NaN and left out of ``mean`` and ``se``.
        """
        n = self.count.to(torch.float64)
        per_step = self.total / n  # NaN where n == 0
        var = (self.total_sq - self.total * per_step) / (n - 1.0)
        var = torch.where(n > 1, var.clamp_min(0.0), math.nan)
        per_step_se = torch.sqrt(var / n)
        defined = per_step[~torch.isnan(per_step)]
        k = defined.numel()
        mean = defined.mean() if k > 0 else per_step.new_tensor(math.nan)
        se = defined.std(correction=1) / math.sqrt(k) if k > 1 else per_step.new_tensor(math.nan)
        w = self.window_count
        w_mean = self.window_total / w
        w_var = (self.window_total_sq - self.window_total * w_mean) / (w - 1.0)
        window_se = torch.sqrt(w_var.clamp_min(0.0) / w) if w > 1 else w.new_tensor(math.nan)
        return {
            "window_se": window_se,
            "per_step": per_step,
            "per_step_se": per_step_se,
            "mean": mean,
            "se": se,
            "count": self.count.clone(),
        }


class OccupancyMSE(_PerStepMetric):
    """Per-step MSE of p(O) grids, :func:`occupancy_mse`.

    Args:
        horizon: number of predicted steps T of each update's ``(B, T, H, W)`` batch.
    """

    def _frame_values(self, target, pred, mask):
        return _mse_values(target, pred)


class DynamicMSE(_PerStepMetric):
    """Per-step dynamic MSE (paper's definition), :func:`dynamic_mse`; ``update`` needs the
    target's dynamic mask."""

    needs_mask = True

    def _frame_values(self, target, pred, mask):
        return _dynamic_mse_values(target, pred, mask)


class DynamicCellMSE(_PerStepMetric):
    """Per-step MSE over the dynamic cells only, :func:`dynamic_cell_mse`; frames with an
    empty mask are left out of their step's count."""

    needs_mask = True

    def _frame_values(self, target, pred, mask):
        return _dynamic_cell_mse_values(target, pred, mask)


class ImageSimilarity(_PerStepMetric):
    """Per-step image similarity, :func:`image_similarity`.

    Args:
        horizon: number of predicted steps T.
        occupied, free: discretization thresholds (defaults :data:`OCCUPIED_THRESHOLD`,
            :data:`FREE_THRESHOLD`).
        chunk: grid pairs per vectorized batch (speed only), as in :func:`image_similarity`.
    """

    def __init__(
        self,
        horizon: int,
        *,
        occupied: float = OCCUPIED_THRESHOLD,
        free: float = FREE_THRESHOLD,
        chunk: int | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(horizon, **kwargs)
        self.occupied, self.free = _check_thresholds(occupied, free)
        self.chunk = _check_chunk(chunk)

    checks_values_first = False

    def _frame_values(self, target, pred, mask):
        terms = _is_terms(target, pred, self.occupied, self.free, self.chunk, check_values=True)
        return terms.sum(dim=-1)


# ---------------------------------------------------------------- the evaluation's metric set
METRIC_NAMES = ("mse", "dynamic_mse", "dynamic_cell_mse", "is")


OCCUPANCY_MODULES = {"occupancy": "", "dynamic_occupancy": "dynamic_"}
"""The :class:`OccupancyScores` entries of :func:`metric_set` and the prefix of their result
names in :data:`OCCUPANCY_NAMES`."""


def metric_set(horizon: int, *, record_windows: bool = False) -> torch.nn.ModuleDict:
    """The evaluation metrics over ``horizon`` predicted steps: one per :data:`METRIC_NAMES`
    and the two :class:`OccupancyScores` (keys ``occupancy``, ``dynamic_occupancy``; results
    :data:`OCCUPANCY_NAMES`). With ``record_windows`` the first keep every window's per-step
    values (:func:`window_values`); the occupancy scores are pooled over cells, not windows."""
    rec = {"record_windows": record_windows}
    return torch.nn.ModuleDict(
        {
            "mse": OccupancyMSE(horizon, **rec),
            "dynamic_mse": DynamicMSE(horizon, **rec),
            "dynamic_cell_mse": DynamicCellMSE(horizon, **rec),
            "is": ImageSimilarity(horizon, **rec),
            "occupancy": OccupancyScores(horizon),
            "dynamic_occupancy": OccupancyScores(horizon, dynamic=True),
        }
    )


def window_values(metrics: torch.nn.ModuleDict) -> dict[str, np.ndarray]:
    """Per metric name (:data:`METRIC_NAMES`), the recorded ``(N, T)`` float64 values of a
    :func:`metric_set` built with ``record_windows=True`` (NaN where undefined)."""
    return {name: metrics[name].windows() for name in METRIC_NAMES}


def _to_float(x: Any) -> float:
    return float(x.item()) if isinstance(x, torch.Tensor) else float(x)


def score_batch(
    target_masses: torch.Tensor,
    mask: torch.Tensor,
    predicted_masses: torch.Tensor,
    metrics: torch.nn.ModuleDict,
) -> None:
    """Update ``metrics`` (:func:`metric_set`) with one batch of predicted frames.

    The metrics run on pignistic ``p(O)`` grids clamped to [0, 1]. Networks and baselines are
    scored by this function alone.

    Args:
        target_masses: ``(B, K, 2, H, W)`` true masses of the ``K`` predicted frames.
        mask: ``(B, K, H, W)`` dynamic masks (0 / 1) of those frames.
        predicted_masses: ``(B, K, 2, H, W)`` predicted masses.
        metrics: the metrics of ``K`` steps.
    """
    with work_threads("pignistic", target_masses.device) as steps:
        with steps.step(target_masses.numel() + predicted_masses.numel()):
            p_true = evidential.pignistic(target_masses.float()).clamp(0.0, 1.0)
            p_pred = evidential.pignistic(predicted_masses.float()).clamp(0.0, 1.0)
            mask = mask.float()
    metrics["mse"].update(p_true, p_pred)
    metrics["dynamic_mse"].update(p_true, p_pred, mask)
    metrics["dynamic_cell_mse"].update(p_true, p_pred, mask)
    metrics["is"].update(p_true, p_pred)
    if "occupancy" in metrics:  # metric sets built before the occupancy scores lack them
        metrics["occupancy"].update(p_true, p_pred)
        metrics["dynamic_occupancy"].update(p_true, p_pred, mask)


def metric_results(metrics: torch.nn.ModuleDict) -> dict[str, dict[str, Any]]:
    """Compute and reset ``metrics``.

    Returns:
        Per metric name (:data:`METRIC_NAMES`, then :data:`OCCUPANCY_NAMES`): ``mean``, ``se``
        and ``window_se`` (float; see :meth:`_PerStepMetric.compute`), ``per_step`` and
        ``per_step_se`` (one float per predicted step), ``count`` (windows per step). The
        occupancy scores add ``pooled`` (over all steps' cells), their ``per_step_se`` and
        ``window_se`` are NaN (:meth:`OccupancyScores.compute`), and ``ece`` and
        ``dynamic_ece`` add ``reliability`` (:meth:`OccupancyScores.reliability`).
    """
    out: dict[str, dict[str, Any]] = {}
    for name in METRIC_NAMES:
        res = metrics[name].compute()
        metrics[name].reset()
        out[name] = {
            "mean": _to_float(res["mean"]),
            "se": _to_float(res["se"]),
            "window_se": _to_float(res["window_se"]),
            "per_step": [float(v) for v in res["per_step"].tolist()],
            "per_step_se": [float(v) for v in res["per_step_se"].tolist()],
            "count": [int(c) for c in res["count"].tolist()],
        }
    for key, prefix in OCCUPANCY_MODULES.items():
        if key not in metrics:
            continue
        module = metrics[key]
        res = module.compute()
        reliability = module.reliability()
        module.reset()
        t = module.horizon
        for score in OCCUPANCY_SCORES:
            r = res[score]
            out[prefix + score] = {
                "mean": _to_float(r["mean"]),
                "se": _to_float(r["se"]),
                "window_se": math.nan,
                "pooled": _to_float(r["pooled"]),
                "per_step": [float(v) for v in r["per_step"].reshape(t).tolist()],
                "per_step_se": [math.nan] * t,
                "count": [int(c) for c in r["count"].reshape(t).tolist()],
            }
        out[prefix + "ece"]["reliability"] = reliability
    return out
