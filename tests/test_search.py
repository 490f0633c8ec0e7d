"""Hyperparameter search: hydra/sweeper=optuna (hydra_plugins/dpocc_optuna_sweeper) searching
alpha on the validation metric the config names, with a persistent SQLite study that resumes
after an interruption (docs/cluster.md, "Hyperparameter search")."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from omegaconf import OmegaConf
from test_train import FAST, SMALL
from toydata import run_train_cli

optuna = pytest.importorskip(
    "optuna",
    minversion="4",
    reason="the search extra is not installed: pip install 'dpocc[search]'",
)
from hydra.errors import HydraException  # noqa: E402
from optuna.distributions import (  # noqa: E402
    CategoricalDistribution,
    FloatDistribution,
    IntDistribution,
)
from optuna.trial import TrialState  # noqa: E402

from hydra_plugins.dpocc_optuna_sweeper.optuna_sweeper import (  # noqa: E402
    OptunaSweeper,
    search_space,
)

ALPHA = "loss.alpha=tag(log, interval(0.1, 100))"


def _search_args(toy_dataset: Path, sweep: Path, extra: list[str] = ()) -> list[str]:
    return [
        "-m",
        "hydra/sweeper=optuna",
        ALPHA,
        "hydra.sweeper.n_trials=2",
        "hydra.sweeper.sampler.seed=0",
        "model=prednet",
        f"data.root={toy_dataset}",
        *SMALL["prednet"],
        *FAST,
        f"hydra.sweep.dir={sweep}",
        *extra,
    ]


def _trials(sweep: Path) -> list[dict[str, str]]:
    with (sweep / "trials.csv").open() as f:
        return list(csv.DictReader(f))


def _study(sweep: Path):
    return optuna.load_study(study_name="dpocc", storage=f"sqlite:///{sweep / 'optuna.db'}")


def test_overrides_become_optuna_distributions():
    space, fixed = search_space(
        [
            ALPHA,
            "loss.masked_weight=interval(0, 2)",
            "data.batch_size=range(2, 9, 2)",
            "model=prednet,double_prong",
            "stage.lr=0.001",
        ]
    )
    assert space == {
        "loss.alpha": FloatDistribution(0.1, 100.0, log=True),
        "loss.masked_weight": FloatDistribution(0.0, 2.0),
        "data.batch_size": IntDistribution(2, 8, step=2),  # Hydra's range excludes its end
        "model": CategoricalDistribution(["prednet", "double_prong"]),
    }
    assert fixed == ["stage.lr=0.001"]
    with pytest.raises(HydraException, match="does not support"):
        search_space(["data.root=glob(*)"])


def test_a_study_keeps_its_search_space(tmp_path):
    sweeper = OptunaSweeper("s", None, "minimize", 2, 1, 0.0, None)
    sweeper._open_study(tmp_path, {"a": FloatDistribution(0.1, 1.0)}, ["b=1"])
    sweeper._open_study(tmp_path, {"a": FloatDistribution(0.1, 1.0)}, ["b=1"])  # same: fine
    with pytest.raises(HydraException, match=r"search_space .* would not be comparable"):
        sweeper._open_study(tmp_path, {"a": FloatDistribution(0.1, 10.0)}, ["b=1"])
    with pytest.raises(HydraException, match="fixed_overrides"):
        sweeper._open_study(tmp_path, {"a": FloatDistribution(0.1, 1.0)}, ["b=2"])
    other = OptunaSweeper("s", None, "maximize", 2, 1, 0.0, None)
    with pytest.raises(HydraException, match="made to minimize"):
        other._open_study(tmp_path, {"a": FloatDistribution(0.1, 1.0)}, ["b=1"])


def test_two_trials_search_alpha_on_the_metric_the_config_names(toy_dataset, tmp_path):
    sweep = tmp_path / "sweep"
    res = run_train_cli(_search_args(toy_dataset, sweep, ["objective=val/is"]), tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    rows = _trials(sweep)
    assert [(r["number"], r["state"]) for r in rows] == [("0", "COMPLETE"), ("1", "COMPLETE")]
    for row in rows:
        run = Path(row["job_dir"])
        assert run.parent == sweep and run.name.startswith(f"{row['number']}_")
        metrics = json.loads((run / "metrics.json").read_text())
        alpha = float(row["params.loss.alpha"])
        assert 0.1 <= alpha <= 100 and metrics["alpha"] == pytest.approx(alpha)
        # the value is the named validation metric (image similarity), not the MSE
        assert float(row["value"]) == pytest.approx(metrics["val"]["is"]["mean"])
        assert float(row["value"]) != pytest.approx(metrics["val"]["mse"]["mean"])
    best = OmegaConf.load(sweep / "best.yaml")
    assert best.objective == "val/is" and best.trials.done == 2
    values = [float(r["value"]) for r in rows]
    assert best.best.value == pytest.approx(min(values))
    best_row = rows[values.index(min(values))]
    assert best.best.number == int(best_row["number"])
    assert f"loss.alpha={best.best.params['loss.alpha']!r}" in best.best.overrides
    assert "objective=val/is" in best.best.overrides and "model=prednet" in best.best.overrides
    study = _study(sweep)
    assert [t.state for t in study.trials] == [TrialState.COMPLETE] * 2


@pytest.mark.slow  # about a minute: two searches, one stopped by Ctrl-C
def test_an_interrupted_search_resumes_the_same_study(toy_dataset, tmp_path):
    """Ctrl-C during the second trial, then the same command: the first trial is kept, the
    interrupted one runs again under a new number, and the study reaches n_trials."""
    sweep = tmp_path / "sweep"
    args = [sys.executable, "-m", "dpocc.train", *_search_args(toy_dataset, sweep)]
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    proc = subprocess.Popen(
        args, cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
    )
    deadline = time.monotonic() + 300
    while not [d for d in sweep.glob("1_*") if d.is_dir()] and proc.poll() is None:
        assert time.monotonic() < deadline, "the second trial never started"
        time.sleep(0.2)
    assert proc.poll() is None, proc.stderr.read()[-3000:]
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode != 0, err[-3000:]
    first = _study(sweep).trials
    assert [t.state for t in first] == [TrialState.COMPLETE, TrialState.FAIL, TrialState.WAITING]
    assert [r["state"] for r in _trials(sweep)] == ["COMPLETE", "INTERRUPTED", "WAITING"]
    kept = Path(_trials(sweep)[0]["job_dir"]) / "metrics.json"
    kept_mtime = kept.stat().st_mtime_ns

    res = run_train_cli(_search_args(toy_dataset, sweep), tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    trials = _study(sweep).trials
    assert [t.state for t in trials] == [TrialState.COMPLETE, TrialState.FAIL, TrialState.COMPLETE]
    assert trials[2].params == trials[1].params  # the interrupted trial, run again
    assert kept.stat().st_mtime_ns == kept_mtime  # the finished trial was not run again
    rows = _trials(sweep)
    assert [r["state"] for r in rows] == ["COMPLETE", "INTERRUPTED", "COMPLETE"]
    assert rows[2]["retry_of"] == "1" and Path(rows[2]["job_dir"]).name.startswith("2_")
    assert (Path(rows[2]["job_dir"]) / "metrics.json").is_file()
    best = OmegaConf.load(sweep / "best.yaml")
    assert best.trials.done == 2 and best.trials.interrupted == 1
    assert best.best.number in (0, 2)


@pytest.mark.slow
def test_a_failing_trial_stops_the_search_and_is_recorded(toy_dataset, tmp_path):
    sweep = tmp_path / "sweep"
    res = run_train_cli(_search_args(toy_dataset, sweep, ["objective=val/loss"]), tmp_path)
    assert res.returncode != 0
    assert "objective must be one of val/mse" in res.stderr
    rows = _trials(sweep)
    assert [r["state"] for r in rows] == ["FAIL"]  # stopped after the first failure
    assert "objective must be one of" in rows[0]["error"]
