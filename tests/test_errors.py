"""Config and data errors of the entry points: one line on stderr, exit status 1, and the full
traceback with HYDRA_FULL_ERROR=1."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from dpocc.errors import ConfigError, one_line, one_line_errors
from dpocc.shards import ShardError

REPO = Path(__file__).resolve().parents[1]


def _run(args: list[str], cwd: Path, full_error: bool = False) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONWARNINGS": "ignore", "PYTHONPATH": str(REPO)}
    env.pop("HYDRA_FULL_ERROR", None)
    if full_error:
        env["HYDRA_FULL_ERROR"] = "1"
    return subprocess.run(
        [sys.executable, "-m", *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=300
    )


def _commands(tmp: Path) -> dict[str, tuple[list[str], str]]:
    """Per entry point: a command with a config or data error, and the line it must print."""
    missing = tmp / "missing"
    (tmp / "not_a_run").mkdir(exist_ok=True)
    return {
        "train": (
            ["dpocc.train", f"data.root={missing}", f"hydra.run.dir={tmp / 'run'}", "threads=1"],
            f"dpocc.train: error: data.root={missing}: no such directory (generate it: python -m "
            "dpocc.generate)",
        ),
        "generate": (
            [
                "dpocc.generate",
                "grid=tiny",
                "dataset.sequence_length=0",
                f"out_dir={tmp / 'data'}",
                f"hydra.run.dir={tmp / 'gen'}",
            ],
            "dpocc.generate: error: dataset.sequence_length must be a positive integer, got 0",
        ),
        "generate-shard": (
            [
                "dpocc.generate",
                "grid=tiny",
                "shard=3/2",
                f"out_dir={tmp / 'data'}",
                f"hydra.run.dir={tmp / 'gen'}",
            ],
            "dpocc.generate: error: shard must be 'i/n', job i of n jobs with 0 <= i < n (e.g. "
            "shard=0/4), got '3/2'",
        ),
        "evaluate": (
            ["dpocc.evaluate", str(tmp / "not_a_run")],
            f"dpocc.evaluate: error: {tmp / 'not_a_run'}: no config.yaml; is this a dpocc "
            "training run directory?",
        ),
        "report": (
            ["dpocc.report", "--baselines", str(missing), "--out", str(tmp / "report")],
            f"dpocc.report: error: {missing / 'test_metrics.json'}: missing; score the baseline "
            "first: python -m dpocc.evaluate --baseline NAME --data DATASET --split test --out "
            f"{missing}",
        ),
    }


@pytest.mark.parametrize("entry", ["train", "generate", "generate-shard"])
def test_a_config_or_data_error_is_one_line_on_stderr(tmp_path, entry):
    args, line = _commands(tmp_path)[entry]
    res = _run(args, tmp_path)
    assert res.returncode == 1, res.stderr
    assert res.stderr.splitlines() == [line]


def test_hydra_full_error_shows_the_traceback(tmp_path):
    args, line = _commands(tmp_path)["train"]
    res = _run(args, tmp_path, full_error=True)
    assert res.returncode != 0
    assert "Traceback (most recent call last)" in res.stderr
    assert line.split(": error: ", 1)[1] in res.stderr and len(res.stderr.splitlines()) > 5


@pytest.mark.parametrize("entry", ["evaluate", "report"])
def test_evaluate_and_report_errors_are_one_line(tmp_path, capsys, monkeypatch, entry):
    """The same printer as above, called in this process (a subprocess costs seconds)."""
    import importlib

    args, line = _commands(tmp_path)[entry]
    main = importlib.import_module(args[0]).main
    monkeypatch.delenv("HYDRA_FULL_ERROR", raising=False)
    with pytest.raises(SystemExit) as info:
        main(args[1:])
    assert info.value.code == 1
    assert capsys.readouterr().err.splitlines() == [line]
    monkeypatch.setenv("HYDRA_FULL_ERROR", "1")
    with pytest.raises(FileNotFoundError, match=line.split(": error: ", 1)[1][:30]):
        main(args[1:])


def test_one_line_errors_prints_exits_and_respects_hydra_full_error(capsys, monkeypatch):
    monkeypatch.delenv("HYDRA_FULL_ERROR", raising=False)
    with pytest.raises(SystemExit) as info, one_line_errors("prog", "job 2 (a=1)"):
        raise ConfigError("x must be > 0, got -1")
    assert info.value.code == 1
    assert capsys.readouterr().err == "prog: error: job 2 (a=1): x must be > 0, got -1\n"
    with pytest.raises(RuntimeError, match="a bug"), one_line_errors("prog"):
        raise RuntimeError("a bug")  # not a config or data error: traceback kept
    monkeypatch.setenv("HYDRA_FULL_ERROR", "1")
    with pytest.raises(ShardError, match="broken"), one_line_errors("prog"):
        raise ShardError("broken")
    assert capsys.readouterr().err == ""


def test_one_line_of_an_error_from_a_dataloader_worker():
    from torch._utils import ExceptionWrapper

    try:
        raise ShardError("/d/segments/a/masses.npy: frame 3: invalid masses at row 1, col 2")
    except ShardError:
        wrapped = ExceptionWrapper(where="in DataLoader worker process 0")
    with pytest.raises(ShardError) as info:
        wrapped.reraise()
    assert "\n" in str(info.value)  # the worker's traceback is in the message
    assert one_line(info.value) == (
        "/d/segments/a/masses.npy: frame 3: invalid masses at row 1, col 2"
    )
    assert one_line(FileNotFoundError(2, "No such file or directory", "/x/y")) == (
        "/x/y: No such file or directory"
    )


def test_pipeline_errors_are_one_line(tmp_path, capsys, monkeypatch):
    import subprocess as sp

    from dpocc import pipeline

    monkeypatch.delenv("HYDRA_FULL_ERROR", raising=False)
    preset = tmp_path / "p.yaml"
    preset.write_text("out: x\nmodels: [prednet]\n")
    with pytest.raises(SystemExit) as info:
        pipeline.main([str(preset)])
    assert info.value.code == 1
    assert capsys.readouterr().err.splitlines() == [
        f"dpocc.pipeline: error: {preset}: the preset lacks the field 'generate'"
    ]
    preset.write_text("out: x\nmodels: [prednet]\ngenerate: []\ntrain: []\n")

    def fail(self):
        raise sp.CalledProcessError(1, [sys.executable, "-m", "dpocc.generate", "grid=tiny"])

    monkeypatch.setattr(pipeline.Pipeline, "run", fail)
    with pytest.raises(SystemExit):
        pipeline.main([str(preset)])
    assert capsys.readouterr().err.splitlines() == [
        f"dpocc.pipeline: error: the step `{sys.executable} -m dpocc.generate grid=tiny` failed "
        "(exit status 1); its error is above"
    ]
