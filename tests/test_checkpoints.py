"""Checkpoint files are read with weights_only=True: a crafted file runs nothing and is refused
with one line naming it, for init_from=, evaluate, resume= and report alike."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import torch

from dpocc import rundir
from dpocc.checkpoints import CheckpointError, read_checkpoint
from dpocc.evaluate import evaluate_run
from dpocc.forecaster import OccupancyForecaster
from dpocc.report import _load_module
from dpocc.rundir import RunDirectory
from dpocc.train import load_init_weights


class _Payload:
    """Unpickling it with weights_only=False would create the marker file."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


def _crafted(path: Path, marker: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"state_dict": {}, "global_step": 3, "payload": _Payload(marker)}, path)
    return path


def _run_dir(tmp_path: Path, marker: Path) -> Path:
    run = tmp_path / "run"
    _crafted(run / rundir.CHECKPOINTS / "last.ckpt", marker)
    _crafted(run / rundir.CHECKPOINTS / "best-epoch000.ckpt", marker)
    (run / rundir.CONFIG).write_text("model: {}\n")
    return run


def test_the_payload_would_run_with_weights_only_false(tmp_path):
    marker = tmp_path / "ran"
    torch.load(_crafted(tmp_path / "x.ckpt", marker), weights_only=False)
    assert marker.exists()  # so the tests below test something


def test_read_checkpoint_refuses_a_crafted_file(tmp_path):
    marker = tmp_path / "ran"
    path = _crafted(tmp_path / "x.ckpt", marker)
    with pytest.raises(CheckpointError, match=r"x\.ckpt: refused") as err:
        read_checkpoint(path)
    assert "\n" not in str(err.value) and not marker.exists()


def test_init_from_evaluate_resume_and_report_refuse_it(tmp_path):
    marker = tmp_path / "ran"
    run = _run_dir(tmp_path, marker)
    module = OccupancyForecaster(
        {"_target_": "dpocc.models.PredNet", "stack_sizes": [2, 4]},
        sequence_length=4,
        extrap_start=None,
        alpha=10.0,
        masked_weight=0.0,
        train_fusion_normalized=False,
        eval_fusion_normalized=True,
    )
    calls = {
        "init_from": lambda: load_init_weights(module, run / "checkpoints" / "last.ckpt"),
        "evaluate": lambda: evaluate_run(run),
        "resume": lambda: RunDirectory(run).resume_checkpoint(run),
        "report": lambda: _load_module(str(run), 5),
    }
    for name, call in calls.items():
        with pytest.raises(CheckpointError, match="refused"):
            call()
        assert not marker.exists(), name


def test_the_command_line_prints_one_line(tmp_path):
    marker = tmp_path / "ran"
    run = _run_dir(tmp_path, marker)
    proc = subprocess.run(
        [sys.executable, "-m", "dpocc.evaluate", str(run)], capture_output=True, text=True
    )
    assert proc.returncode == 1 and not marker.exists()
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "refused" in lines[0] and "best-epoch000.ckpt" in lines[0]


def test_a_truncated_checkpoint_is_named(tmp_path):
    path = tmp_path / "t.ckpt"
    torch.save({"state_dict": {"w": torch.zeros(1000)}}, path)
    path.write_bytes(path.read_bytes()[:500])
    with pytest.raises(CheckpointError, match=r"t\.ckpt: not a readable checkpoint"):
        read_checkpoint(path)
    with pytest.raises(FileNotFoundError, match="no such checkpoint"):
        read_checkpoint(tmp_path / "missing.ckpt")
