"""Paired differences over the evaluated windows (dpocc.paired) and their Table I columns."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from dpocc import paired
from dpocc.errors import ConfigError
from dpocc.metrics import METRIC_NAMES
from dpocc.report import load_results, table1
from dpocc.report import main as report_main


def test_paired_difference_hand_case():
    """Three windows of two steps. Window means of A - R: (0.1 + 0.3) / 2 = 0.2, 0.1 (its second
    step undefined in R), (0.4 + 0.2) / 2 = 0.3; mean 0.2, sd 0.1, SE 0.1 / sqrt(3)."""
    r = np.array([[1.0, 1.0], [2.0, np.nan], [0.0, 0.5]])
    a = np.array([[1.1, 1.3], [2.1, 7.0], [0.4, 0.7]])
    d = paired.paired_difference(a, r)
    assert d.n == 3
    assert d.mean == pytest.approx(0.2, abs=1e-12)
    assert d.se == pytest.approx(0.1 / np.sqrt(3), rel=1e-9)
    assert d.resolved  # 0.2 > 2 * 0.0577
    assert not paired.paired_difference(a[:1], r[:1]).resolved  # one window: SE unknown
    assert np.isnan(paired.paired_difference(a[:1], r[:1]).se)
    # a window without a step defined on both sides is left out
    r2 = r.copy()
    r2[1] = np.nan
    assert paired.paired_difference(a, r2).n == 2
    assert paired.paired_difference(a, r2).mean == pytest.approx(0.25)


def test_paired_difference_matches_numpy_and_the_unpaired_means():
    rng = np.random.default_rng(0)
    hard = rng.gamma(2.0, 1.0, size=(200, 1))  # a hard window is hard for both
    r = hard * (1 + 0.1 * rng.standard_normal((200, 15)))
    a = r * 0.97 + 0.01 * rng.standard_normal((200, 15))
    d = paired.paired_difference(a, r)
    w = (a - r).mean(axis=1)
    assert d.mean == pytest.approx(w.mean(), rel=1e-12)
    assert d.se == pytest.approx(w.std(ddof=1) / np.sqrt(200), rel=1e-12)
    # without NaN the paired mean is the difference of the means over windows and steps
    assert d.mean == pytest.approx(a.mean() - r.mean(), rel=1e-9)
    unpaired = np.hypot(a.mean(1).std(ddof=1), r.mean(1).std(ddof=1)) / np.sqrt(200)
    assert d.se < unpaired / 5 and d.resolved


def _windows(values: dict[str, np.ndarray], ids: list[tuple[str, int]]) -> paired.WindowValues:
    seg = np.array([s for s, _ in ids])
    start = np.array([t for _, t in ids], dtype=np.int64)
    return paired.WindowValues(seg, start, values)


def test_align_reorders_matching_windows_and_refuses_others():
    ids = [("a", 0), ("a", 8), ("b", 0)]
    a = _windows({"mse": np.arange(6.0).reshape(3, 2)}, ids)
    b = _windows({"mse": np.arange(6.0).reshape(3, 2)[::-1]}, ids[::-1])
    assert np.array_equal(paired.align(a, b).values["mse"], a.values["mse"])
    c = _windows({"mse": np.zeros((3, 2))}, [("a", 0), ("a", 8), ("c", 0)])
    with pytest.raises(ConfigError) as err:
        paired.align(a, c, ("PredNet", "Vacuous"))
    msg = str(err.value)
    assert "\n" not in msg and "PredNet and Vacuous were scored on different windows" in msg
    with pytest.raises(ConfigError, match="predicted 2 and 3 steps"):
        paired.align(a, _windows({"mse": np.zeros((3, 3))}, ids))


def test_seed_average_averages_each_window_over_the_seeds():
    ids = [("a", 0), ("b", 0)]
    s0 = _windows({"mse": np.array([[1.0, np.nan], [3.0, 5.0]])}, ids)
    s1 = _windows({"mse": np.array([[3.0, 2.0], [1.0, np.nan]])[::-1]}, ids[::-1])
    avg = paired.seed_average([s0, s1])
    assert np.array_equal(avg.values["mse"], np.array([[2.0, 2.0], [2.0, 5.0]]))
    assert avg.meta["seeds"] == 2


def test_windows_file_round_trip_is_atomic_and_checked(tmp_path):
    values = {"mse": np.array([[0.1, 0.2], [0.3, np.nan]])}
    path = paired.save_windows(tmp_path / "test_windows.npz", ["s", "t"], [0, 4], values, {"x": 1})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["test_windows.npz"]  # no temporary
    w = paired.load_windows(path)
    assert w.identities() == [("s", 0), ("t", 4)] and w.meta == {"format": 1, "x": 1}
    assert np.array_equal(w.values["mse"], values["mse"], equal_nan=True)
    paired.check_results(w, {"mse": {"per_step": [0.2, 0.2]}}, "results")
    with pytest.raises(ConfigError, match="another evaluation"):
        paired.check_results(w, {"mse": {"per_step": [0.2, 0.3]}}, "results")
    (tmp_path / "bad.npz").write_bytes(b"nope")
    with pytest.raises(ConfigError, match="not a per-window results file"):
        paired.load_windows(tmp_path / "bad.npz")


# ------------------------------------------------------------------ Table I's columns

IDS = [("seg-a", 0), ("seg-a", 8), ("seg-b", 0)]
UNITS = {"mse": 1e-2, "dynamic_mse": 1e-3, "dynamic_cell_mse": 1e-1, "is": 1.0}


def _result_dir(
    root: Path, name: str, model: str, per_window: np.ndarray | None, params: int = 0
) -> Path:
    """A result directory (a baseline's layout, or a run's ``eval/``) whose metric ``m`` has
    the per-window values ``per_window * UNITS[m]``, ``per_window (windows, steps)``."""
    base = model in ("persistence", "ego_persistence", "vacuous", "constant_velocity")
    run = root / name
    out = run if base else run / "eval"
    out.mkdir(parents=True)
    pw = np.asarray(per_window, dtype=float)
    res = {"model": model, "parameters": params, "extrap_start": 5, "step_seconds": 0.1}
    res["checkpoint"] = None if base else "best.ckpt"
    values = {}
    for m in METRIC_NAMES:
        v = pw * UNITS[m]
        values[m] = v
        per_step = v.mean(axis=0)
        res[m] = {
            "mean": float(per_step.mean()),
            "se": float(per_step.std(ddof=1) / np.sqrt(len(per_step))),
            "window_se": float(v.mean(1).std(ddof=1) / np.sqrt(len(v))),
            "per_step": per_step.tolist(),
            "per_step_se": [0.0] * v.shape[1],
            "count": [len(v)] * v.shape[1],
        }
    if per_window is not None:
        ids = IDS[: len(pw)]
        paired.save_windows(
            out / "test_windows.npz", [s for s, _ in ids], [t for _, t in ids], values
        )
    (out / "test_metrics.json").write_text(json.dumps(res))
    return run


def _cells(line: str) -> list[str]:
    assert line.startswith("| ") and line.endswith(" |")
    return line[2:-2].split(" | ")


def test_table1_paired_columns_hand_case(tmp_path):
    """Double prong per window (two steps) and three others; Δ per window is hand-computed."""
    dp = np.array([[3.0, 3.0], [4.0, 4.0], [5.0, 5.0]])
    net = dp + np.array([[0.4, 0.6], [0.5, 0.5], [0.5, 0.7]])  # d = 0.5, 0.5, 0.6
    pers = dp + np.array([[1.0, 2.0], [0.0, 2.0], [3.0, 1.0]])  # d = 1.5, 1.0, 2.0
    vac = dp + 5.0
    runs = [_result_dir(tmp_path, "dp", "DoubleProng", dp, 212_156)]
    runs.append(_result_dir(tmp_path, "net", "PredNet", net, 120_526))
    bases = [
        _result_dir(tmp_path, "persistence", "persistence", pers),
        _result_dir(tmp_path, "vacuous", "vacuous", vac),
    ]
    results = load_results(runs, baselines=bases)
    md = table1(results, tmp_path)
    table, *notes = md.strip().split("\n\n")
    lines = table.splitlines()
    assert lines[0].endswith(
        "| paper IS | Δ MSE vs ref ×1e-2 | Δ MSE vs best baseline ×1e-2 | Δ dynamic MSE vs ref "
        "×1e-3 | Δ dynamic MSE vs best baseline ×1e-3 | Δ IS vs ref | Δ IS vs best baseline |"
    )
    cells = [_cells(line) for line in lines[2:]]
    assert [c[0] for c in cells] == ["Double-prong", "PredNet", "Persistence", "Vacuous"]
    # the paper's three columns stay where they were, after params and the two cost columns
    assert cells[0][7:10] == ["3.17", "2.03", "5.86"] and cells[2][7:10] == ["", "", ""]
    d_net = np.array([0.5, 0.5, 0.6])  # PredNet - double prong, per window
    se_net = d_net.std(ddof=1) / np.sqrt(3)  # 0.0333: resolved
    assert cells[1][10] == f"**+{d_net.mean():.3f} ± {se_net:.3f}**" == "**+0.533 ± 0.033**"
    d_pers = np.array([1.5, 1.0, 2.0])  # persistence - double prong
    assert cells[2][10] == f"**+1.50 ± {d_pers.std(ddof=1) / np.sqrt(3):.2f}**"
    assert cells[0][10] == "ref" and cells[2][11] == "ref"  # each against itself
    d_dp = -d_pers  # double prong - persistence, the best baseline (lowest mean)
    assert cells[0][11] == f"**{d_dp.mean():+.2f} ± {d_dp.std(ddof=1) / np.sqrt(3):.2f}**"
    assert cells[3][10] == "**+5.00 ± 0.00**"  # the same offset in every window
    # IS (unit 1) shows the same numbers as MSE x1e-2, in its own columns
    assert cells[1][14] == cells[1][10]
    assert notes[0].startswith("↓: lower is better")
    assert "reference row, Double-prong" in notes[1] and "over the 3 test windows" in notes[1]
    assert "**Bold**: resolved, |Δ| > 2 SE" in notes[1] and "MSE: Persistence" in notes[1]
    with (tmp_path / "table1.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert rows[1]["reference"] == "Double-prong" and rows[1]["seeds"] == "1"
    assert float(rows[1]["mse_diff_ref_x1e-2"]) == pytest.approx(d_net.mean())
    assert float(rows[1]["mse_diff_ref_se_x1e-2"]) == pytest.approx(se_net)
    assert rows[1]["mse_diff_ref_resolved"] == "True"
    assert float(rows[0]["is_diff_baseline"]) == pytest.approx(d_dp.mean())
    assert rows[0]["is_best_baseline"] == "Persistence"
    assert float(rows[1]["dynamic_mse_diff_ref_x1e-3"]) == pytest.approx(d_net.mean())


def test_table1_old_results_seeds_and_mismatched_windows(tmp_path, capsys):
    dp = np.array([[3.0, 3.0], [4.0, 4.0], [5.0, 5.0]])
    off0 = np.array([[0.2, 0.2], [0.4, 0.4], [0.3, 0.3]])
    off1 = np.array([[0.4, 0.4], [0.4, 0.4], [0.7, 0.7]])
    seed0 = _result_dir(tmp_path, "net0", "PredNet", dp + off0)
    seed1 = _result_dir(tmp_path, "net1", "PredNet", dp + off1)
    for run, seed in ((seed0, 0), (seed1, 1)):
        (run / "overrides.yaml").write_text(f"- seed={seed}\n")
    old = _result_dir(tmp_path, "old", "MIM", dp, 10)
    (old / "eval" / "test_windows.npz").unlink()  # written before per-window values were kept
    ref = _result_dir(tmp_path, "dp", "DoubleProng", dp)
    results = load_results([seed0, seed1, old, ref])
    assert [r["label"] for r in results] == [
        "Double-prong",
        "MIM",
        "PredNet, seed=0",
        "PredNet, seed=1",
    ]
    table, *notes = table1(results, tmp_path).strip().split("\n\n")
    cells = [_cells(line) for line in table.splitlines()[2:]]
    # the two seeds are one configuration: per window (0.3, 0.4, 0.5), averaged first
    d = np.array([0.3, 0.4, 0.5])
    expected = f"**+{d.mean():.3f} ± {d.std(ddof=1) / np.sqrt(3):.3f}**"  # SE 0.058
    assert cells[2][10] == cells[3][10] == expected
    assert cells[1][10:] == [""] * 6  # MIM: no per-window values
    assert any("No Δ for MIM" in n for n in notes)
    assert any("seeds per row: 1, 0, 2, 2" in n for n in notes)
    assert any(
        "no-skill baseline with the lowest value of that metric (MSE: none" in n for n in notes
    )
    # windows of another dataset are refused, in one line
    other = tmp_path / "other"
    other.mkdir()
    _result_dir(other, "vacuous", "vacuous", dp[:2] + 5)
    out = tmp_path / "r"
    with pytest.raises(SystemExit):
        report_main([str(ref), "--baselines", str(other / "vacuous"), "--out", str(out)])
    err = [ln for ln in capsys.readouterr().err.strip().splitlines() if "warning" not in ln]
    assert len(err) == 1 and "were scored on different windows (3 and 2" in err[0]
