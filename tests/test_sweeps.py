"""Sweeps: ``python -m dpocc.report --sweep`` on hand-made job directories (fast), then end to
end (slow: ``make test-all``): a two-stage multirun (``stages=[one_step,recursive]``), its
TensorBoard HPARAMS, resuming it into the same directory, and the report of it."""

from __future__ import annotations

import csv
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from omegaconf import OmegaConf

from dpocc.baselines import DISPLAY_NAMES as BASELINE_NAMES
from dpocc.evaluate import evaluate_baseline

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")

JOB = [
    "model=prednet",
    "model.stack_sizes=[2,8,16]",
    "stage.sequence_length=8",
    "stage.max_epochs=1",
    "data.batch_size=2",
    "data.samples_per_epoch=4",
    "data.num_workers=0",
    "threads=1",
    "~callbacks.progress",
    "figure_every_n_epochs=0",
    "trainer.num_sanity_val_steps=0",
    "stages=[one_step,recursive]",
]


def _run(module: str, args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    return subprocess.run(
        [sys.executable, "-m", module, *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )


@pytest.fixture(scope="module")
def sweep(toy_dataset, tmp_path_factory) -> Path:
    """A finished two-job, two-stage alpha sweep on the toy dataset."""
    tmp = tmp_path_factory.mktemp("sweep")
    sweep_dir = tmp / "multirun"
    args = ["-m", *JOB, "loss.alpha=1,10", f"data.root={toy_dataset}"]
    res = _run("dpocc.train", [*args, f"hydra.sweep.dir={sweep_dir}"], tmp)
    assert res.returncode == 0, res.stderr[-3000:]
    return sweep_dir


def _jobs(sweep_dir: Path) -> list[Path]:
    return sorted(p for p in sweep_dir.iterdir() if p.is_dir())


@pytest.mark.slow
def test_every_job_trains_both_stages_the_second_from_the_first(sweep):
    jobs = _jobs(sweep)
    assert len(jobs) == 2
    for job, alpha in zip(jobs, (1.0, 10.0), strict=True):
        one, two = job / "one_step", job / "recursive"
        first = json.loads((one / "metrics.json").read_text())
        second = json.loads((two / "metrics.json").read_text())
        assert (first["stage"], second["stage"]) == ("one_step", "recursive")
        assert first["alpha"] == second["alpha"] == alpha
        init = OmegaConf.load(two / "config.yaml").init_from
        assert Path(init) == one / first["best_checkpoint"]
        # the best epoch's validation is recorded beside the last one, and is tested
        assert second["val_best"]["epoch"] == 0 and second["test"]["mse"]["mean"] > 0


def _events(run: Path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    from tensorboard.plugins.hparams import plugin_data_pb2

    acc = EventAccumulator(str(run / "tb"), size_guidance={"scalars": 0})
    acc.Reload()
    content = acc.PluginTagToContent("hparams")["_hparams_/session_start_info"]
    start = plugin_data_pb2.HParamsPluginData.FromString(content).session_start_info
    hparams = {}
    for key, value in start.hparams.items():
        kind = value.WhichOneof("kind")
        hparams[key] = getattr(value, kind)
    return acc, hparams


@pytest.mark.slow
def test_tensorboard_hparams_hold_the_swept_values_and_the_real_metrics(sweep):
    for job, alpha in zip(_jobs(sweep), (1.0, 10.0), strict=True):
        for stage in ("one_step", "recursive"):
            run = job / stage
            summary = json.loads((run / "metrics.json").read_text())
            acc, hparams = _events(run)
            assert hparams["alpha"] == alpha and hparams["stage"] == stage
            assert "loss.alpha" not in hparams  # logged once, as the module's alpha
            assert hparams["model"] == "PredNet"
            for split, key in (("val", "val_best"), ("test", "test")):
                for metric in ("mse", "dynamic_mse", "is"):
                    values = [e.value for e in acc.Scalars(f"hp/{split}_{metric}")]
                    assert values and math.isfinite(values[-1])
                    assert values[-1] == pytest.approx(summary[key][metric]["mean"], rel=1e-6)


@pytest.mark.slow
def test_report_sweep_writes_one_row_per_job_and_the_baselines(sweep, toy_dataset, tmp_path):
    out = tmp_path / "report"
    res = _run("dpocc.report", ["--sweep", str(sweep), "--out", str(out)], tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    assert (out / "sweep.png").stat().st_size > 10_000
    md = (out / "sweep.md").read_text().splitlines()
    assert md[0].startswith("| job | loss.alpha | model | stage |")
    rows = list(csv.DictReader((out / "sweep.csv").open()))
    assert [r["model"] for r in rows] == [
        "PredNet",
        "PredNet",
        "persistence",
        "ego_persistence",
        "vacuous",
        "constant_velocity",
    ]
    assert [r["loss.alpha"] for r in rows[:2]] == ["1", "10"]
    for row, job in zip(rows, _jobs(sweep), strict=False):
        summary = json.loads((job / "recursive" / "metrics.json").read_text())
        assert row["stage"] == "recursive"
        assert float(row["val_mse"]) == pytest.approx(summary["val_best"]["mse"]["mean"])
        assert float(row["test_is_se"]) == pytest.approx(summary["test"]["is"]["se"])
    # the baselines scored on the jobs' windows, as `python -m dpocc.evaluate --baseline` does
    own = evaluate_baseline("persistence", toy_dataset, tmp_path / "own", extrap_start=5)
    assert float(rows[2]["test_mse"]) == pytest.approx(own["mse"]["mean"])
    assert float(rows[2]["test_dynamic_mse_se"]) == pytest.approx(own["dynamic_mse"]["se"])


@pytest.mark.slow
def test_a_sweep_run_again_into_its_directory_resumes_the_stopped_stage(sweep, tmp_path):
    import shutil

    copy = tmp_path / "multirun"
    shutil.copytree(sweep, copy)
    first, second = _jobs(copy)
    kept = (first / "recursive" / "metrics.json").read_bytes()
    stamp = (first / "recursive" / "metrics.json").stat().st_mtime_ns
    (second / "recursive" / "metrics.json").unlink()  # as if stopped after its last epoch
    # the job directories hold the sweep's original paths in their configs: run from the copy
    root = OmegaConf.load(first / "one_step" / "config.yaml").data.root
    args = ["-m", *JOB, "loss.alpha=1,10", f"data.root={root}", f"hydra.sweep.dir={copy}"]
    res = _run("dpocc.train", args, tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "finished already" in res.stdout and "resuming stage recursive" in res.stdout
    assert (first / "recursive" / "metrics.json").stat().st_mtime_ns == stamp
    assert (first / "recursive" / "metrics.json").read_bytes() == kept
    resumed = json.loads((second / "recursive" / "metrics.json").read_text())
    assert resumed["stage"] == "recursive" and resumed["test"]["mse"]["mean"] > 0


def test_report_sweep_without_a_finished_job_is_one_line(tmp_path):
    (tmp_path / "0_loss.alpha=1").mkdir()
    res = _run("dpocc.report", ["--sweep", str(tmp_path), "--out", str(tmp_path / "r")], tmp_path)
    assert res.returncode == 1
    assert res.stderr.strip().splitlines() == [
        f"dpocc.report: error: --sweep {tmp_path}: no finished job (a job directory with "
        "metrics.json, or <job>/<stage>/metrics.json)"
    ]
    assert not (tmp_path / "r").exists()  # the failed report leaves no empty folder behind


VAL_LIMITED = [*(o for o in JOB if not o.startswith("stages=")), "stage=recursive"]


def test_report_sweep_of_jobs_with_a_val_limit(toy_dataset, tmp_path):
    """A sweep setting data.val_limit (as the demo and paper experiments do) once crashed the
    report ('Subset' object has no attribute 'sequence_length') while scoring the baselines on
    the limited validation windows, leaving an empty output folder."""
    sweep_dir = tmp_path / "multirun"
    args = ["-m", *VAL_LIMITED, "data.val_limit=2", "loss.alpha=1", f"data.root={toy_dataset}"]
    res = _run("dpocc.train", [*args, f"hydra.sweep.dir={sweep_dir}"], tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    out = tmp_path / "report"
    res = _run("dpocc.report", ["--sweep", str(sweep_dir), "--out", str(out)], tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    rows = list(csv.DictReader((out / "sweep.csv").open()))
    assert [r["model"] for r in rows] == [
        "PredNet",
        "persistence",
        "ego_persistence",
        "vacuous",
        "constant_velocity",
    ]
    # the baselines' validation on the jobs' 2 windows, their test on every test window
    val = evaluate_baseline("vacuous", toy_dataset, tmp_path / "v", split="val", limit=2)
    whole = evaluate_baseline("vacuous", toy_dataset, tmp_path / "w", split="val")
    test = evaluate_baseline("vacuous", toy_dataset, tmp_path / "t")
    assert val["mse"]["count"] == [2] * 3 and whole["mse"]["count"][0] > 2
    assert float(rows[3]["val_mse"]) == pytest.approx(val["mse"]["mean"])
    assert float(rows[3]["val_mse"]) != pytest.approx(whole["mse"]["mean"])
    assert float(rows[3]["test_mse"]) == pytest.approx(test["mse"]["mean"])


def _metric(mean: float) -> dict:
    return {"mean": mean, "se": mean / 10, "per_step": [mean], "per_step_se": [0.0], "count": [3]}


def _fake_job(sweep_dir: Path, num: int, alpha: str, data: Path, mse: float) -> Path:
    """A job directory as ``stages=[one_step,recursive]`` leaves it, without training."""
    job = sweep_dir / f"{num}_loss.alpha={alpha}"
    for stage, extrap in (("one_step", None), ("recursive", 5)):
        run = job / stage
        run.mkdir(parents=True)
        config = {
            "data": {"root": str(data), "val_limit": None},
            "stage": {"name": stage, "extrap_start": extrap},
            "trainer": {"max_epochs": 3},
        }
        OmegaConf.save(OmegaConf.create(config), run / "config.yaml")
        OmegaConf.save(
            OmegaConf.create([f"loss.alpha={alpha}", f"stage={stage}"]), run / "overrides.yaml"
        )
        metrics = {name: _metric(mse * k) for k, name in enumerate(("mse", "dynamic_mse", "is"), 1)}
        summary = {
            "model": "DoubleProng",
            "parameters": 212_156,
            "stage": stage,
            "epochs": 3,
            "val": {n: _metric(9.0) for n in metrics},  # the last epoch: not the one compared
            "val_best": {**metrics, "epoch": 1},
            "test": {n: {**_metric(v["mean"] * 2), "window_se": 0.5} for n, v in metrics.items()},
        }
        (run / "metrics.json").write_text(json.dumps(summary))
    return job


def test_report_sweep_on_job_directories(toy_dataset, tmp_path):
    from dpocc.sweeps import sweep_report

    sweep_dir = tmp_path / "multirun"
    for num, (alpha, mse) in enumerate((("1", 0.02), ("10", 0.01), ("100", 0.03))):
        _fake_job(sweep_dir, num, alpha, toy_dataset, mse)
    stopped = sweep_dir / "3_loss.alpha=1000" / "one_step"
    stopped.mkdir(parents=True)
    (stopped / "config.yaml").write_text("{}")
    out = tmp_path / "report"
    written = sweep_report(sweep_dir, out)
    assert written["keys"] == ["loss.alpha"]
    rows = list(csv.DictReader((out / "sweep.csv").open()))
    assert [r["loss.alpha"] for r in rows[:3]] == ["1", "10", "100"]
    assert [r["stage"] for r in rows[:3]] == ["recursive"] * 3
    assert [float(r["val_mse"]) for r in rows[:3]] == pytest.approx([0.02, 0.01, 0.03])
    assert [float(r["test_is"]) for r in rows[:3]] == pytest.approx([0.12, 0.06, 0.18])
    assert float(rows[1]["val_dynamic_mse_se"]) == pytest.approx(0.002)
    assert rows[1]["val_mse_window_se"] == "" and float(rows[1]["test_mse_window_se"]) == 0.5
    assert [r["model"] for r in rows[3:]] == [
        "persistence",
        "ego_persistence",
        "vacuous",
        "constant_velocity",
    ]
    own = evaluate_baseline("vacuous", toy_dataset, tmp_path / "own", split="val", extrap_start=5)
    assert float(rows[5]["val_is"]) == pytest.approx(own["is"]["mean"])
    assert 0 < own["mse"]["window_se"] < own["mse"]["mean"]  # the sampling error, measured
    assert float(rows[5]["val_mse_window_se"]) == pytest.approx(own["mse"]["window_se"])
    md, *notes = (out / "sweep.md").read_text().strip().split("\n\n")
    md = md.splitlines()
    assert md[2] == (
        "| 0 | 1 | Double-prong | stage 2 | 212,156 |  |  | 3 | 2.00 ± 0.20 | 40.00 ± 4.00 "
        "| 0.06 ± 0.01 | 4.00 ± 0.40 | 80.00 ± 8.00 | 0.12 ± 0.01 |"
        + "  |"
        * 6  # no per-window values: no Δ
    )
    assert len(md) == 2 + 3 + 4  # head, three jobs, four baselines; the stopped job left out
    assert md[0].endswith("| Δ test IS vs ref | Δ test IS vs best baseline |")
    assert any("No Δ for job 0, job 1, job 2" in n for n in notes)
    # the jobs' metrics.json have no cost (written before it was measured); the baselines do
    cost_note = next(n for n in notes if n.startswith("params:"))
    assert "No cost for job 0, job 1, job 2:" in cost_note
    persistence = [c.strip() for c in md[5].strip("|").split("|")]
    assert persistence[2] == "Persistence" and persistence[4:6] == ["0", "0"]
    assert float(persistence[6].replace(",", "")) > 0  # windows per second
    assert rows[0]["flops_per_window"] == "" and rows[3]["flops_per_window"] == "0"
    assert float(rows[3]["windows_per_second"]) > 0 and rows[3]["cost_device"] == "cpu"
    assert (out / "sweep.png").stat().st_size > 10_000
    # the baselines against the best of them, on their per-window values
    best = min(rows[3:], key=lambda r: float(r["test_mse"]))
    assert all(r["test_mse_best_baseline"] == BASELINE_NAMES[best["model"]] for r in rows)
    assert best["test_mse_diff_baseline"] == "0.0" and rows[0]["test_mse_diff_baseline"] == ""
    _paired_jobs(sweep_dir, out, tmp_path)


def test_report_sweep_refuses_jobs_on_different_datasets(toy_dataset, tmp_path):
    from toydata import make_toy_dataset

    from dpocc.errors import ConfigError
    from dpocc.identity import dataset_identity, describe
    from dpocc.sweeps import sweep_report

    other = make_toy_dataset(tmp_path / "other", seed=1)
    sweep_dir = tmp_path / "multirun"
    for num, (alpha, data) in enumerate((("1", toy_dataset), ("10", other))):
        run = _fake_job(sweep_dir, num, alpha, toy_dataset, 0.01) / "recursive"
        summary = json.loads((run / "metrics.json").read_text())
        summary["dataset"] = dataset_identity(data)  # job 1 tested on the other dataset
        (run / "metrics.json").write_text(json.dumps(summary))
    out = tmp_path / "report"
    with pytest.raises(ConfigError) as err:
        sweep_report(sweep_dir, out)
    ours, theirs = describe(dataset_identity(toy_dataset)), describe(dataset_identity(other))
    assert str(err.value) == (
        f"job 0 and job 1 were scored on different datasets: job 0 on {ours}, job 1 on "
        f"{theirs}; report each dataset's results in a table of its own"
    )
    assert not out.exists()  # refused before anything was scored or written
    res = _run("dpocc.report", ["--sweep", str(sweep_dir), "--out", str(out)], tmp_path)
    assert res.returncode == 1 and not out.exists()
    assert res.stderr.strip().splitlines() == [f"dpocc.report: error: {err.value}"]


def _paired_jobs(sweep_dir: Path, out: Path, tmp_path: Path) -> None:
    """Jobs 0 and 1 given per-window test values (0.9 and 0.8 times persistence's), as their
    own test after training leaves them: job 1's Δ to job 0, the reference, is paired."""
    from dpocc import paired
    from dpocc.sweeps import sweep_report

    pers = paired.load_windows(out / "baselines" / "persistence" / "test_windows.npz")
    ids = pers.identities()
    for job, factor in ((0, 0.9), (1, 0.8)):
        (run,) = sweep_dir.glob(f"{job}_*/recursive")
        values = {m: v * factor for m, v in pers.values.items()}
        paired.save_windows(
            run / "test_windows.npz", [s for s, _ in ids], [t for _, t in ids], values
        )
        summary = json.loads((run / "metrics.json").read_text())
        for m, v in values.items():
            per_step = np.nanmean(v, axis=0)
            summary["test"][m] = {**summary["test"].get(m, {}), "per_step": per_step.tolist()}
            summary["test"][m]["mean"] = float(per_step.mean())
        (run / "metrics.json").write_text(json.dumps(summary))
    sweep_report(sweep_dir, out)
    rows = list(csv.DictReader((out / "sweep.csv").open()))
    assert rows[0]["test_reference"] == "job 0" and rows[0]["test_is_diff_ref"] == "0.0"
    d = (-0.1 * pers.values["is"]).mean(axis=1)  # job 1 - job 0, per window
    assert float(rows[1]["test_is_diff_ref"]) == pytest.approx(d.mean())
    assert float(rows[1]["test_is_diff_ref_se"]) == pytest.approx(d.std(ddof=1) / np.sqrt(len(d)))
    assert rows[2]["test_is_diff_ref"] == ""  # job 2: no per-window values
    md = (out / "sweep.md").read_text()
    assert "reference row, job 0" in md and "No Δ for job 2:" in md


def test_a_sweep_of_a_model_and_a_number_draws_one_line_per_model(tmp_path, monkeypatch):
    """-m model=double_prong,prednet loss.alpha=1,10 once joined both models' points in one
    zig-zag line per split, with no legend per model; and a narrow MSE range on a log axis had
    one tick label."""
    from types import SimpleNamespace

    import dpocc.sweeps as sweeps

    figures = []
    monkeypatch.setattr(sweeps, "save_figure", lambda fig, path, **kw: figures.append(fig))
    rows = []
    for j, (model, alpha) in enumerate(
        [(m, a) for m in ("double_prong", "prednet") for a in (1, 10)]
    ):
        value = {k: {"mean": 0.03 + 0.001 * j, "se": 0.001} for k, _, _ in sweeps.SWEEP_METRICS}
        overrides = {"model": model, "loss.alpha": str(alpha)}
        rows.append(
            {
                "description": SimpleNamespace(overrides=overrides),
                "job": f"job {j}",
                "val": value,
                "test": value,
            }
        )
    base = [
        {"name": "persistence", "test": {k: {"mean": 0.05} for k, _, _ in sweeps.SWEEP_METRICS}}
    ]
    sweeps._plot(rows, ["model", "loss.alpha"], base, tmp_path / "sweep.png")
    (fig,) = figures
    mse = fig.axes[0]
    assert mse.get_xlabel() == "loss.alpha" and mse.get_yscale() == "linear"
    lines = [ln for ln in mse.get_lines() if ln.get_marker() in ("o", "s")]  # not the caps
    assert len(lines) == 4 and all(len(ln.get_xdata()) == 2 for ln in lines)  # model x split
    names = fig.legends[0].get_texts()
    assert {t.get_text() for t in names} >= {"model=double_prong: test", "model=prednet: val"}
