"""Paired statistics: each evaluated window's metrics, and differences between models scored on
the same windows (docs/metrics.md, "Paired differences").

Networks and baselines are scored on the same test windows, so the difference of two of them has
a much smaller error than their separate errors suggest: a hard window is hard for both. The
evaluation therefore keeps, beside ``<split>_metrics.json``, ``<split>_windows.npz``
(:func:`save_windows`): per metric a ``(N, T)`` float64 array of the value of each of the ``N``
windows at each of the ``T`` predicted steps (NaN where the metric is undefined, e.g. the
dynamic-cell MSE of a frame without dynamic cells), and each window's identity (its segment's
name and its first frame), so that two results are matched window by window.

The paired difference of a row A to a reference R on one metric (:func:`paired_difference`):
per window ``d_w`` = the mean over the steps where both are defined of ``A_w - R_w``; the
difference is the mean of the ``d_w`` and its standard error ``std(d, ddof=1) / sqrt(n)`` over
the ``n`` windows. It is *resolved* when ``|mean| > 2 SE``. Runs that differ only in their seed
(:data:`SEED_KEYS`) are one configuration: their per-window values are averaged over the seeds
first (:func:`seed_average`). :func:`compare` computes the differences of a table's rows to its
reference row and to its best no-skill baseline.
"""

from __future__ import annotations

import json
import math
from collections.abc import Hashable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dpocc.atomic import atomic_write, storage_errors
from dpocc.errors import ConfigError

__all__ = [
    "SEED_KEYS",
    "WINDOWS_FORMAT",
    "Comparison",
    "PairedDifference",
    "WindowValues",
    "align",
    "check_results",
    "compare",
    "load_windows",
    "notes",
    "paired_difference",
    "save_windows",
    "seed_average",
    "windows_path",
]

WINDOWS_FORMAT = 1
"""Version of the ``<split>_windows.npz`` layout (its ``format`` entry)."""

SEED_KEYS = ("seed", "data.seed")
"""Override keys that name a repetition of a configuration, not another configuration."""

REFERENCE_MODEL = "DoubleProng"
"""The network whose row is the reference of the paired differences, when it is shown."""


def windows_path(directory: str | Path, split: str = "test") -> Path:
    """``<directory>/<split>_windows.npz``, beside ``<split>_metrics.json``."""
    return Path(directory) / f"{split}_windows.npz"


@dataclass
class WindowValues:
    """The per-window metrics of one evaluation.

    Attributes:
        segments: ``(N,)`` str, the segment of each window.
        starts: ``(N,)`` int64, each window's first frame in its segment.
        values: metric name -> ``(N, T)`` float64, the metric (in its own unit: p(O) squared
            for the MSEs, cells for IS) of each window at each predicted step; NaN where
            undefined.
        meta: what was evaluated (``model``, ``split``, ``extrap_start``, ...).
        path: the file it was read from, if any (for messages).
    """

    segments: np.ndarray
    starts: np.ndarray
    values: dict[str, np.ndarray]
    meta: dict[str, Any] = field(default_factory=dict)
    path: str = ""

    def __len__(self) -> int:
        return len(self.starts)

    @property
    def steps(self) -> int:
        """The number of predicted steps T."""
        return next(iter(self.values.values())).shape[1] if self.values else 0

    def identities(self) -> list[tuple[str, int]]:
        """``(segment, start)`` of each window, in order."""
        return [(str(s), int(t)) for s, t in zip(self.segments, self.starts, strict=True)]


def save_windows(
    path: str | Path,
    segments: Sequence[str],
    starts: Sequence[int],
    values: Mapping[str, np.ndarray],
    meta: Mapping[str, Any] | None = None,
) -> Path:
    """Write the per-window metrics to ``path`` (``.npz``) atomically (a temporary file in the
    same directory, then :func:`os.replace`: :func:`dpocc.atomic.atomic_write`); a full or
    read-only disk is a :class:`dpocc.atomic.StorageError`, the earlier file left unchanged.

    Args:
        segments, starts: ``(N,)`` identities of the windows (segment name, first frame).
        values: metric name -> ``(N, T)`` float64 values (NaN where undefined).
        meta: JSON-serialisable description (model, split, extrap_start, ...).
    """
    path = Path(path)
    seg = np.asarray([str(s) for s in segments], dtype=str)
    start = np.asarray(starts, dtype=np.int64).reshape(-1)
    n = len(start)
    if seg.shape != (n,):
        raise ValueError(f"segments must be ({n},) like starts, got shape {seg.shape}")
    arrays = {}
    for name, v in values.items():
        v = np.asarray(v, dtype=np.float64)
        if v.ndim != 2 or v.shape[0] != n:
            raise ValueError(f"values[{name!r}] must be ({n}, T), got shape {v.shape}")
        arrays[f"metric_{name}"] = v
    info = {"format": WINDOWS_FORMAT, **(meta or {})}
    with storage_errors(path.parent):
        path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(path, "wb") as fh:
        np.savez_compressed(
            fh, segment=seg, start=start, meta=np.asarray(json.dumps(info)), **arrays
        )
    return path


def load_windows(path: str | Path) -> WindowValues:
    """Read a file of :func:`save_windows`; a file of another layout is a :class:`ConfigError`."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            values = {k[len("metric_") :]: z[k] for k in z.files if k.startswith("metric_")}
            out = WindowValues(z["segment"], z["start"], values, meta, str(path))
    except (OSError, KeyError, ValueError) as err:
        raise ConfigError(f"{path}: not a per-window results file ({err})") from None
    if meta.get("format") != WINDOWS_FORMAT:
        raise ConfigError(
            f"{path}: per-window format {meta.get('format')!r}, this dpocc reads {WINDOWS_FORMAT}"
        )
    return out


def check_results(windows: WindowValues, results: Mapping[str, Any], source: str) -> None:
    """Refuse per-window values that are not those of ``results`` (a ``<split>_metrics.json``):
    each metric's per-step mean over the windows must equal its ``per_step`` (relative 1e-9;
    NaN where both are NaN). A file left by another evaluation fails here."""
    for name, v in windows.values.items():
        if name not in results or "per_step" not in results[name]:
            continue
        shown = np.asarray(results[name]["per_step"], dtype=np.float64)
        ok = ~np.isnan(v)
        with np.errstate(invalid="ignore"):
            per_step = np.where(ok, v, 0.0).sum(0) / ok.sum(0)
        if per_step.shape != shown.shape or not np.allclose(
            per_step, shown, rtol=1e-9, atol=0.0, equal_nan=True
        ):
            raise ConfigError(
                f"{windows.path}: its per-window {name} does not give the per-step means of "
                f"{source} (written by another evaluation?); evaluate again"
            )


def align(a: WindowValues, b: WindowValues, names: tuple[str, str] = ("A", "B")) -> WindowValues:
    """``b`` with its windows in the order of ``a``'s; refuse windows that do not match.

    Raises:
        ConfigError: different windows, repeated windows or a different number of steps, in
            one line naming both.
    """
    ids_a, ids_b = a.identities(), b.identities()
    if a.steps != b.steps:
        raise ConfigError(
            f"{names[0]} and {names[1]} predicted {a.steps} and {b.steps} steps per window; "
            "score them with the same --extrap-start"
        )
    index_b = {w: i for i, w in enumerate(ids_b)}
    if len(index_b) != len(ids_b) or len(set(ids_a)) != len(ids_a):
        raise ConfigError(f"{names[0]} or {names[1]}: a window appears twice in its results")
    if ids_a == ids_b:
        return b
    only = [w for w in ids_a if w not in index_b] or [w for w in ids_b if w not in set(ids_a)]
    if only or len(ids_a) != len(ids_b):
        seg, start = only[0] if only else ("?", -1)
        raise ConfigError(
            f"{names[0]} and {names[1]} were scored on different windows ({len(ids_a)} and "
            f"{len(ids_b)}; {seg} from frame {start} is in one only); score both on the same "
            "dataset and split"
        )
    order = np.asarray([index_b[w] for w in ids_a])
    values = {k: v[order] for k, v in b.values.items()}
    return WindowValues(a.segments.copy(), a.starts.copy(), values, dict(b.meta), b.path)


def seed_average(runs: Sequence[WindowValues], names: Sequence[str] | None = None) -> WindowValues:
    """The per-window values of several seeds of one configuration, averaged over the seeds
    (per window and step, over the seeds where the value is defined; NaN where none is),
    in the windows' order of the first run. Windows must match (:func:`align`)."""
    if not runs:
        raise ValueError("seed_average needs at least one run")
    if len(runs) == 1:
        return runs[0]
    names = list(names or [r.path or f"run {i}" for i, r in enumerate(runs)])
    first = runs[0]
    aligned = [
        first,
        *(align(first, r, (names[0], n)) for r, n in zip(runs[1:], names[1:], strict=True)),
    ]
    values = {}
    for key in first.values:
        if not all(key in r.values for r in aligned):
            continue
        stack = np.stack([r.values[key] for r in aligned])  # (S, N, T)
        ok = ~np.isnan(stack)
        count = ok.sum(0)
        with np.errstate(invalid="ignore"):
            values[key] = np.where(count > 0, np.where(ok, stack, 0.0).sum(0) / count, np.nan)
    meta = {**first.meta, "seeds": len(runs)}
    return WindowValues(first.segments, first.starts, values, meta, first.path)


@dataclass(frozen=True)
class PairedDifference:
    """A paired difference A - R on one metric, in the metric's unit.

    Attributes:
        mean: the mean over windows of each window's mean difference over its steps.
        se: its standard error over the windows, ``std(d, ddof=1) / sqrt(n)``; NaN for n < 2.
        n: windows with at least one step where both are defined.
    """

    mean: float
    se: float
    n: int

    @property
    def resolved(self) -> bool:
        """``|mean| > 2 se`` (False when the error is unknown)."""
        return bool(math.isfinite(self.se) and abs(self.mean) > 2.0 * self.se)


def paired_difference(a: np.ndarray, r: np.ndarray) -> PairedDifference:
    """The paired difference of ``a`` to the reference ``r`` over the same windows.

    Args:
        a, r: ``(N, T)`` values of the same ``N`` windows (in the same order) and ``T`` steps;
            NaN where undefined.

    Returns:
        Per window ``d_w = mean over the steps where both are defined of a_w - r_w`` (windows
        without such a step left out); the mean of ``d`` and its standard error.
    """
    a = np.asarray(a, dtype=np.float64)
    r = np.asarray(r, dtype=np.float64)
    if a.shape != r.shape or a.ndim != 2:
        raise ValueError(f"a and r must be (N, T) of one shape, got {a.shape} and {r.shape}")
    both = ~(np.isnan(a) | np.isnan(r))
    steps = both.sum(axis=1)
    with np.errstate(invalid="ignore"):
        d = np.where(both, a - r, 0.0).sum(axis=1) / np.maximum(steps, 1)
    d = d[steps > 0]
    n = len(d)
    mean = float(d.mean()) if n else math.nan
    se = float(d.std(ddof=1) / math.sqrt(n)) if n > 1 else math.nan
    return PairedDifference(mean, se, n)


# ---------------------------------------------------------------- a table's comparisons

REF = "ref"
"""The cell of a row against itself (the reference, or the best baseline)."""


@dataclass
class Comparison:
    """The paired differences of a table's rows (:func:`compare`).

    Attributes:
        reference: label of the reference row (None: no network row with per-window values).
        best_baseline: metric -> label of the best no-skill baseline (lowest mean) with
            per-window values, or None.
        to_reference, to_baseline: one dict per row, metric -> :class:`PairedDifference`,
            :data:`REF` (the row is the reference itself, or one of its seeds), or None (no
            per-window values on one side).
        seeds: per row, the seeds averaged in its configuration's values (0: no per-window
            values).
        missing: labels of the rows without per-window values.
        windows: the number of windows compared (0 when nothing was).
    """

    reference: str | None
    best_baseline: dict[str, str | None]
    to_reference: list[dict[str, Any]]
    to_baseline: list[dict[str, Any]]
    seeds: list[int]
    missing: list[str]
    windows: int = 0


def config_key(name: str, stage: str | None, overrides: Mapping[str, str]) -> Hashable:
    """What names a configuration: the network, its stage and its overrides, the seeds
    (:data:`SEED_KEYS`) left out."""
    return (name, stage, tuple(sorted((k, v) for k, v in overrides.items() if k not in SEED_KEYS)))


def compare(rows: Sequence[Mapping[str, Any]], metrics: Sequence[str]) -> Comparison:
    """Paired differences of every row to the reference row and to the best baseline.

    Args:
        rows: in table order, each with ``label``; ``model``; ``baseline`` (bool); ``group``
            (hashable: rows of one group are seeds of one configuration, see
            :func:`config_key`); ``windows`` (:class:`WindowValues` or None); and per metric
            ``{"mean": ...}`` (to choose the best baseline).
        metrics: the metric names compared.

    The reference is the first double-prong row (:data:`REFERENCE_MODEL`) with per-window
    values, else the first network row with them; its whole group (all its seeds) is the
    reference. The best baseline of a metric is the baseline row with per-window values and the
    lowest mean. Windows of the rows compared must match (:func:`align`).
    """
    n = len(rows)
    has = [r.get("windows") is not None for r in rows]
    missing = [r["label"] for r, h in zip(rows, has, strict=True) if not h]
    groups: dict[Hashable, list[int]] = {}
    for i, r in enumerate(rows):
        groups.setdefault(r["group"], []).append(i)
    averaged: dict[Hashable, WindowValues] = {}
    seeds_of: dict[Hashable, int] = {}
    first = next((i for i in range(n) if has[i]), None)
    for key, members in groups.items():
        with_windows = [i for i in members if has[i]]
        if not with_windows:
            continue
        labels = [rows[i]["label"] for i in with_windows]
        runs = [rows[i]["windows"] for i in with_windows]
        if first is not None:  # every row on the windows of the first, in its order
            runs = [
                align(rows[first]["windows"], w, (rows[first]["label"], lb))
                for w, lb in zip(runs, labels, strict=True)
            ]
        averaged[key] = seed_average(runs, labels)
        seeds_of[key] = len(with_windows)
    networks = [i for i in range(n) if has[i] and not rows[i]["baseline"]]
    ref = next((i for i in networks if rows[i]["model"] == REFERENCE_MODEL), None)
    if ref is None and networks:
        ref = networks[0]
    bases = [i for i in range(n) if has[i] and rows[i]["baseline"]]
    best = {}
    for m in metrics:
        scored = [i for i in bases if _finite(rows[i].get(m, {}).get("mean"))]
        best[m] = min(scored, key=lambda i: rows[i][m]["mean"]) if scored else None
    to_ref: list[dict[str, Any]] = [{} for _ in range(n)]
    to_base: list[dict[str, Any]] = [{} for _ in range(n)]
    for i, r in enumerate(rows):
        mine = averaged.get(r["group"]) if has[i] else None
        for m in metrics:
            to_ref[i][m] = _difference(mine, r["group"], ref, rows, averaged, m)
            to_base[i][m] = _difference(mine, r["group"], best[m], rows, averaged, m)
    return Comparison(
        reference=None if ref is None else rows[ref]["label"],
        best_baseline={m: None if best[m] is None else rows[best[m]]["label"] for m in metrics},
        to_reference=to_ref,
        to_baseline=to_base,
        seeds=[seeds_of.get(r["group"], 0) if has[i] else 0 for i, r in enumerate(rows)],
        missing=missing,
        windows=0 if first is None else len(rows[first]["windows"]),
    )


def _finite(x: Any) -> bool:
    return x is not None and math.isfinite(float(x))


def _difference(
    mine: WindowValues | None,
    group: Hashable,
    other: int | None,
    rows: Sequence[Mapping[str, Any]],
    averaged: Mapping[Hashable, WindowValues],
    metric: str,
) -> PairedDifference | str | None:
    if mine is None or other is None:
        return None
    if rows[other]["group"] == group:
        return REF
    theirs = averaged[rows[other]["group"]]
    if metric not in mine.values or metric not in theirs.values:
        return None
    return paired_difference(mine.values[metric], theirs.values[metric])


def notes(comparison: Comparison, titles: Mapping[str, str], split: str = "test") -> list[str]:
    """The footnote lines (Markdown) of a table's paired-difference columns; ``titles`` names
    the metrics."""
    c = comparison
    lines = []
    if c.windows:
        best = ", ".join(
            f"{titles.get(m, m)}: {label or 'none'}" for m, label in c.best_baseline.items()
        )
        lines.append(
            f"Δ vs ref: paired difference to the reference row, {c.reference or 'none'} "
            f"(`ref`); Δ vs best baseline: to the no-skill baseline with the lowest value of "
            f"that metric ({best}). Each ± is the paired standard error over the {c.windows} "
            f"{split} windows (per window, the mean over the steps of the difference; "
            'docs/metrics.md, "Paired differences"). **Bold**: resolved, |Δ| > 2 SE. '
            "Negative: lower (better) than the row it is compared with."
        )
    if any(k > 1 for k in c.seeds):
        lines.append(
            "Rows that differ only in their seed are one configuration: each window's values "
            "are averaged over its seeds before the difference, so those rows show the same Δ "
            f"(seeds per row: {', '.join(str(k) for k in c.seeds)})."
        )
    if c.missing:
        lines.append(
            f"No Δ for {', '.join(c.missing) if c.windows else 'any row'}: no per-window "
            f"values (`{split}_windows.npz`) beside the results, written before dpocc kept "
            "them; `python -m dpocc.evaluate` again gives them."
        )
    if c.windows and c.reference is None:
        lines.append("No Δ vs ref: no network row has per-window values.")
    return lines


def format_difference(d: PairedDifference | str | None, scale: float) -> str:
    """A Markdown cell: ``+0.12 ± 0.03`` (2 to 4 decimals, enough for two significant digits
    of the SE), in bold when resolved; ``ref`` for the row itself; empty without per-window
    values."""
    if d is None:
        return ""
    if isinstance(d, str):
        return d
    if not math.isfinite(d.mean):
        return ""
    if not math.isfinite(d.se):
        return f"{d.mean * scale:+.2f} ± ?"
    se, mean = d.se * scale, d.mean * scale
    tiny = se <= 1e-12 * (abs(mean) + 1.0)  # rounding noise of a constant offset
    digits = 2 if tiny else min(4, max(2, 1 - math.floor(math.log10(se))))
    text = f"{mean:+.{digits}f} ± {se:.{digits}f}"
    return f"**{text}**" if d.resolved else text


def csv_difference(d: PairedDifference | str | None, scale: float) -> list[Any]:
    """``[mean, se, resolved]`` scaled for a CSV row; ``[0, 0, False]`` for the row itself,
    empty cells without per-window values."""
    if d is None:
        return ["", "", ""]
    if isinstance(d, str):
        return [0.0, 0.0, False]
    return [d.mean * scale, d.se * scale, d.resolved]
