"""Paired differences at fixed horizons, against a case computed by hand."""

from __future__ import annotations

import math

import numpy as np

from dpocc.horizons import horizon_differences, horizon_table
from dpocc.paired import WindowValues

N, T = 4, 15


def _windows(values: dict[str, np.ndarray], order=None) -> WindowValues:
    segs = np.array([f"s{i}" for i in range(N)])
    starts = np.zeros(N, dtype=np.int64)
    if order is not None:  # the same windows in another order
        segs = segs[order]
        values = {k: v[order] for k, v in values.items()}
    return WindowValues(segs, starts, values)


def _row(label, model, group, windows, baseline=False):
    return {
        "label": label,
        "model": model,
        "group": group,
        "baseline": baseline,
        "windows": windows,
        "step_seconds": 0.1,
    }


def test_cells_are_the_paired_difference_at_one_step_with_seeds_averaged():
    rng = np.random.default_rng(0)
    base = {m: rng.uniform(1, 2, (N, T)) for m in ("mse", "dynamic_mse", "is")}
    seed_a = {m: v - 0.5 for m, v in base.items()}  # lower everywhere
    seed_b = {m: v.copy() for m, v in base.items()}
    seed_b["mse"][:, 4] += np.array([0.1, 0.2, 0.3, 0.6])  # step 5 (0.5 s) differs per window
    rows = [
        _row("Net, seed=0", "PredNet", "g", _windows(seed_a)),
        _row("Net, seed=1", "PredNet", "g", _windows(seed_b, order=[2, 0, 3, 1])),
        _row("Persistence", "persistence", "p", _windows(base), baseline=True),
    ]
    (diff,) = horizon_differences(rows, ["persistence", "constant_velocity"])
    assert diff["label"] == "Net" and diff["seeds"] == 2 and diff["baseline"] == "Persistence"
    d = (np.array([-0.5, -0.5, -0.5, -0.5]) + np.array([0.1, 0.2, 0.3, 0.6])) / 2  # by hand
    cell = diff["cells"][("mse", 0.5)]
    assert cell.n == N and math.isclose(cell.mean, d.mean())
    assert math.isclose(cell.se, d.std(ddof=1) / math.sqrt(N))
    one_s = diff["cells"][("mse", 1.0)]  # step 10: -0.25 in every window, no spread
    assert math.isclose(one_s.mean, -0.25) and one_s.se < 1e-12
    md = horizon_table(rows, ["persistence"])
    assert "| Net | 2 | -10.00 ± 5.40 | " in md  # x 1e2, unresolved: not bold
    assert "MSE 1.5 s ×1e-2" in md and "IS 1.5 s |" in md


def test_beyond_the_prediction_a_horizon_is_empty_and_the_verdict_counts_cells():
    short = {m: np.ones((N, 5)) for m in ("mse", "dynamic_mse", "is")}
    worse = {m: v + np.arange(N)[:, None] * 0.01 + 1 for m, v in short.items()}
    rows = [
        _row("Net", "PredNet", "g", _windows(worse)),
        _row("Persistence", "persistence", "p", _windows(short), baseline=True),
    ]
    (diff,) = horizon_differences(rows, ["persistence"])
    assert diff["cells"][("is", 1.0)] is None and diff["cells"][("is", 0.5)].mean > 1
    assert "| **+101.50 ± 0.65** |  |  |" in horizon_table(rows, ["persistence"])  # 1.015 x 1e2
    assert horizon_table(rows, ["persistence"]).count("| 0 / 3 / 0 |") == 1


def test_no_table_when_every_horizon_lies_beyond_the_prediction():
    short = {m: np.ones((N, 3)) for m in ("mse", "dynamic_mse", "is")}
    rows = [
        _row("Net", "PredNet", "g", _windows(short)),
        _row("Persistence", "persistence", "p", _windows(short), baseline=True),
    ]
    assert horizon_table(rows, ["persistence"]) == ""
