"""The pipeline's seeds and parallel jobs, with the steps recorded instead of run."""

from __future__ import annotations

import json
import subprocess
import threading
import time
from pathlib import Path

import pytest
from omegaconf import OmegaConf

import dpocc.pipeline as pipeline
from dpocc import rundir
from dpocc.errors import ConfigError
from dpocc.pipeline import Pipeline


def _preset(tmp_path: Path, **changes) -> Path:
    preset = tmp_path / "p.yaml"
    base = {
        "name": "p",
        "out": str(tmp_path / "out"),
        "data_root": str(tmp_path / "data"),
        "generate": [],
        "train": ["debug=fast"],
        "models": ["double_prong", "prednet"],
        "baselines": [],
    }
    OmegaConf.save({**base, **changes}, preset)
    return preset


def _scalars(tb: Path, points: list[tuple[int, float]]) -> None:
    from torch.utils.tensorboard import SummaryWriter

    with SummaryWriter(str(tb)) as writer:
        for step, value in points:
            writer.add_scalar("val/mse", value, step)


class _FakeSteps:
    """Stands in for the step commands: a training step makes its run's checkpoint and
    metrics.json; records the commands, and how many ran at once."""

    def __init__(self, fail_on: str | None = None) -> None:
        self.commands: list[list[str]] = []
        self.running = self.most = 0
        self.lock = threading.Lock()
        self.fail_on = fail_on

    def __call__(self, cmd: list[str], log: Path | None = None) -> float:
        with self.lock:
            self.commands.append(cmd)
            self.running += 1
            self.most = max(self.most, self.running)
        time.sleep(0.05)
        with self.lock:
            self.running -= 1
        if self.fail_on and any(self.fail_on in c for c in cmd):
            raise subprocess.CalledProcessError(1, cmd)
        if "dpocc.train" in cmd:
            run = Path(next(c for c in cmd if c.startswith("hydra.run.dir=")).split("=", 1)[1])
            (run / rundir.CHECKPOINTS).mkdir(parents=True)
            (run / rundir.CHECKPOINTS / "best-epoch000.ckpt").write_text("")
            summary = {"global_step": 64, "epochs": 2, "stopped_by": "early_stopping"}
            (run / rundir.METRICS).write_text(json.dumps(summary))
            _scalars(run / "tb", [(32, 0.5), (64, 0.25)])
        if "dpocc.evaluate" in cmd:
            out = rundir.eval_metrics(Path(cmd[-1]), "test")
            out.parent.mkdir(parents=True, exist_ok=True)
            out.write_text("{}")
        return 0.5


def test_seeds_get_their_own_runs_and_two_jobs_run_side_by_side(tmp_path, monkeypatch):
    steps = _FakeSteps()
    monkeypatch.setattr(pipeline, "_run", steps)
    monkeypatch.setattr(Pipeline, "report", lambda self, runs, baselines: self.out / "report")
    pipe = Pipeline(str(_preset(tmp_path, seeds={"double_prong": [0, 3]}, jobs=2)))
    result = pipe.run()
    out = tmp_path / "out" / "runs"
    assert result["runs"] == [
        str(out / "double_prong" / "seed0" / "recursive"),
        str(out / "double_prong" / "seed3" / "recursive"),
        str(out / "prednet" / "recursive"),
    ]
    trains = [c for c in steps.commands if "dpocc.train" in c]
    assert len(trains) == 6 and steps.most == 2
    seed3 = [c for c in trains if "seed=3" in c]
    assert next(c for c in seed3 if "stage=recursive" in c)[-1] == (
        f"init_from={out / 'double_prong' / 'seed3' / 'one_step' / 'checkpoints'}"
        "/best-epoch000.ckpt"
    )
    assert not any(c.startswith("seed=") for c in trains[-1])  # prednet: the config's seed
    timings = OmegaConf.load(tmp_path / "out" / "timings.json")
    assert timings["runs/double_prong/seed3/one_step"] == 0.5 and len(timings) == 6
    table = (tmp_path / "out" / "runs.md").read_text().splitlines()
    assert len(table) == 2 + 6
    assert table[4] == "| double_prong | 3 | one_step | 64 | 2 | early_stopping | 0.25 | 64 | 0.0 |"
    assert table[-1].startswith("| prednet |  | recursive | 64 |")


def test_after_a_failure_no_new_chain_starts_and_the_error_is_raised(tmp_path, monkeypatch):
    steps = _FakeSteps(fail_on="model=double_prong")
    monkeypatch.setattr(pipeline, "_run", steps)
    models = ["double_prong", "prednet", "predrnnpp", "mim"]
    pipe = Pipeline(str(_preset(tmp_path, models=models, jobs=2)))
    with pytest.raises(subprocess.CalledProcessError):
        pipe.run()
    started = {c for cmd in steps.commands for c in cmd if c.startswith("model=")}
    assert started <= {"model=double_prong", "model=prednet"}  # mim, predrnnpp never began


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"jobs": 0}, "jobs=0 is not a positive integer"),
        ({"seeds": {"prednet": [0, "a"]}}, "seeds.prednet=[0, 'a'] is not a list of ints"),
    ],
)
def test_bad_jobs_and_seeds_are_refused_before_anything_runs(tmp_path, changes, message):
    with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace("]", r"\]")):
        Pipeline(str(_preset(tmp_path, **changes)))
