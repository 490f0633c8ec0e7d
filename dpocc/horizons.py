"""Paired differences at chosen prediction horizons: does each network beat a no-skill
baseline at 0.5, 1.0 and 1.5 s? (``table_horizons.md`` of :mod:`dpocc.report`.)

Table I's paired differences (:mod:`dpocc.paired`) average each window over the 15 predicted
steps. Here each cell is the paired difference at one step ``k`` alone: per window
``d_w = A_w[k] - B_w[k]`` (A: a network configuration, its seeds averaged per window first,
:func:`dpocc.paired.seed_average`; B: a baseline), its mean over the windows where both are
defined and the standard error ``std(d, ddof=1) / sqrt(n)``. The step of a horizon ``h`` seconds
is ``round(h / step_seconds)`` (1-based; 0.1 s steps: 0.5 s is step 5). A cell is *resolved*
when ``|mean| > 2 SE``; negative means the network's value is lower. For all three metrics lower
is better, so a resolved negative cell is a win, a resolved positive one a loss.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from typing import Any

from dpocc.paired import PairedDifference, align, paired_difference, seed_average

__all__ = ["HORIZONS_S", "horizon_differences", "horizon_table"]

HORIZONS_S = (0.5, 1.0, 1.5)
"""The horizons of the table, in seconds."""

# metric key, title, scale of the printed values, unit
METRICS = (
    ("mse", "MSE", 1e2, "×1e-2"),
    ("dynamic_mse", "dynamic MSE", 1e3, "×1e-3"),
    ("is", "IS", 1.0, ""),
)


def _step(horizon_s: float, step_seconds: float, steps: int) -> int | None:
    """The 0-based index of the predicted step at ``horizon_s`` seconds, or None beyond."""
    k = round(horizon_s / step_seconds)
    return k - 1 if 1 <= k <= steps else None


def horizon_differences(
    rows: Sequence[Mapping[str, Any]],
    baselines: Sequence[str],
    horizons: Sequence[float] = HORIZONS_S,
    metrics: Sequence[str] = tuple(m for m, _, _, _ in METRICS),
) -> list[dict[str, Any]]:
    """Per network configuration and baseline, the paired difference of every metric at every
    horizon.

    Args:
        rows: results as :func:`dpocc.paired.compare` takes them (``label``, ``model``,
            ``baseline``, ``group``, ``windows``), plus ``step_seconds``.
        baselines: the baseline ``model`` names to compare with (rows without per-window
            values are skipped).
        horizons: seconds.
        metrics: metric names of the per-window values.

    Returns:
        One dict per network configuration (its first row's ``label``, ``seeds``) and baseline
        (``baseline``: its label), with ``cells[(metric, horizon)]`` a
        :class:`~dpocc.paired.PairedDifference` or None (horizon beyond the prediction).
    """
    with_windows = [r for r in rows if r.get("windows") is not None]
    if not with_windows:
        return []
    first = with_windows[0]["windows"]
    groups: dict[Any, list[Mapping[str, Any]]] = {}
    for r in with_windows:
        if not r.get("baseline"):
            groups.setdefault(r["group"], []).append(r)
    base_rows = {r["model"]: r for r in with_windows if r.get("baseline")}
    out = []
    for members in groups.values():
        runs = [align(first, r["windows"], ("first row", r["label"])) for r in members]
        mine = seed_average(runs, [r["label"] for r in members])
        step_s = float(members[0].get("step_seconds", 0.1))
        for name in baselines:
            base = base_rows.get(name)
            if base is None:
                continue
            theirs = align(first, base["windows"], ("first row", base["label"]))
            cells: dict[tuple[str, float], PairedDifference | None] = {}
            for m in metrics:
                a, b = mine.values[m], theirs.values[m]
                for h in horizons:
                    k = _step(h, step_s, a.shape[1])
                    cells[(m, h)] = None if k is None else paired_difference(a[:, [k]], b[:, [k]])
            label = members[0]["label"]
            if len(members) > 1:  # the configuration, not its first seed
                label = re.sub(r",? ?seed=\d+", "", label).strip(", ")
            out.append(
                {"label": label, "seeds": len(members), "baseline": base["label"], "cells": cells}
            )
    return out


def _cell(d: PairedDifference | None, scale: float) -> str:
    if d is None or d.n == 0:
        return ""
    text = f"{d.mean * scale:+.2f} ± {d.se * scale:.2f}"
    return f"**{text}**" if d.resolved else text


def _verdict(cells: Mapping[tuple[str, float], PairedDifference | None]) -> str:
    wins = sum(1 for d in cells.values() if d is not None and d.resolved and d.mean < 0)
    losses = sum(1 for d in cells.values() if d is not None and d.resolved and d.mean > 0)
    defined = sum(1 for d in cells.values() if d is not None and d.n > 0)
    return f"{wins} / {losses} / {defined - wins - losses}"


def horizon_table(
    rows: Sequence[Mapping[str, Any]],
    baselines: Sequence[str],
    horizons: Sequence[float] = HORIZONS_S,
) -> str:
    """``table_horizons.md``: one table per baseline, a row per network configuration, a column
    per metric and horizon, and a last column counting the resolved wins / losses / unresolved
    cells (horizons beyond the prediction not counted). Empty when no row has per-window values
    or every horizon lies beyond the predicted steps."""
    diffs = horizon_differences(rows, baselines, horizons)
    if not diffs:
        return ""
    parts = []
    cols = [(m, t, s, u, h) for m, t, s, u in METRICS for h in horizons]
    n = next((d.n for r in diffs for d in r["cells"].values() if d is not None), None)
    if n is None:  # every horizon beyond the predicted steps
        return ""
    for base in dict.fromkeys(r["baseline"] for r in diffs):
        head = "| network | seeds | " + " | ".join(
            f"{t} {h:g} s {u}".strip() for _, t, _, u, h in cols
        )
        lines = [
            f"### Against {base}",
            "",
            head + " | wins / losses / unresolved |",
            "|---|---|" + "---|" * len(cols) + "---|",
        ]
        for r in (r for r in diffs if r["baseline"] == base):
            cells = [_cell(r["cells"][(m, h)], s) for m, _, s, _, h in cols]
            lines.append(
                f"| {r['label']} | {r['seeds']} | "
                + " | ".join(cells)
                + f" | {_verdict(r['cells'])} |"
            )
        parts.append("\n".join(lines))
    note = (
        "Each cell: the network's value minus the baseline's at that prediction time alone, "
        f"paired over the same {n} test windows (a configuration's seeds averaged per window "
        "first), ± its standard error. **Bold**: resolved (|Δ| > 2 SE). Lower is better for "
        "all three metrics: a bold negative cell is a win over the baseline, a bold positive "
        "one a loss."
    )
    return "# Paired differences at fixed horizons\n\n" + "\n\n".join(parts) + f"\n\n{note}\n"
