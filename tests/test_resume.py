"""Interrupted and resumed training runs (issue 13, "Runs a researcher can trust", section 1) and
the quiet training log (issue 12, section 5).

Every comparison of a resumed run with an uninterrupted one is exact (weights bit for bit,
metrics.json equal): the runs use threads=1 (FAST), because the thread count changes how torch
splits some reductions, so with threads=auto even two uninterrupted runs differ in the last bits.
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import re
import signal
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf
from test_train import FAST, SMALL, _cfg, _net_state, compose_train
from toydata import run_train_cli

from dpocc.data import EpochSampler, ResumableLoader
from dpocc.pipeline import Pipeline
from dpocc.resume import StopOnSignal
from dpocc.train import ConfigError, TrainingInterrupted, train

# 3 epochs of 3 steps (6 windows, batches of 2): step 5 is in the middle of the second epoch.
EPOCHS = ["stage.max_epochs=3", "data.samples_per_epoch=6"]
TINY = ["model=prednet", *SMALL["prednet"], *FAST, *EPOCHS]
# A warning line as Python or Lightning prints it, or one of the messages issue 12 lists.
WARNING = re.compile(r"warn|\.py:\d+: |litlogger|LeafSpec|ckpt_path", re.IGNORECASE)


def _strict_json(path: Path) -> dict:
    def no_constant(name: str):
        raise ValueError(f"{path}: {name} is not JSON")

    return json.loads(path.read_text(), parse_constant=no_constant)


def _results(path: Path) -> dict:
    """metrics.json without the test's timings (its cost's windows per second and forward
    seconds measure the machine, not the run)."""
    out = _strict_json(path)
    for key in ("windows_per_second", "forward_seconds"):
        out.get("cost", {}).pop(key, None)
    return out


def _snapshot(root: Path) -> dict[str, tuple[str, int]]:
    """Every path under ``root`` with its content hash and modification time."""
    out = {}
    for p in sorted(root.rglob("*")):
        key = str(p.relative_to(root))
        if p.is_file():
            out[key] = (hashlib.sha256(p.read_bytes()).hexdigest(), p.stat().st_mtime_ns)
        else:
            out[key] = ("dir", 0)
    return out


def _scalars(run: Path) -> dict[str, list[tuple]]:
    """TensorBoard's view of a run: ``tag: [(step, value)]`` of scalars, ``[(step,)]`` of images,
    with what a restarted writer purged already hidden (as TensorBoard shows it)."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run / "tb"), size_guidance={"scalars": 0, "images": 0})
    acc.Reload()
    out: dict[str, list[tuple]] = {}
    for tag in acc.Tags()["scalars"]:
        out[tag] = [(e.step, "nan" if math.isnan(e.value) else e.value) for e in acc.Scalars(tag)]
    for tag in acc.Tags()["images"]:
        out[f"image:{tag}"] = [(e.step,) for e in acc.Images(tag)]
    return out


def _csv_rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _signal_at(step: int, name: str, once: Path) -> list[str]:
    return [
        "+callbacks.signal._target_=signal_at.SignalAt",
        f"+callbacks.signal.step={step}",
        f"+callbacks.signal.signal={name}",
        f"+callbacks.signal.once={once}",
    ]


@pytest.fixture(scope="module")
def reference(toy_dataset, tmp_path_factory) -> Path:
    """An uninterrupted run of 3 epochs, through the command line (its log is checked too)."""
    run = tmp_path_factory.mktemp("reference") / "run"
    res = run_train_cli(
        [*TINY, f"data.root={toy_dataset}", f"hydra.run.dir={run}"], run.parent, False
    )
    assert res.returncode == 0, res.stderr[-3000:]
    (run.parent / "log.txt").write_text(res.stdout + res.stderr)
    return run


# ------------------------------------------------------------------------ the training loader
def _indices(loader) -> list[list[int]]:
    return [b.tolist() for b in loader]


@pytest.mark.parametrize("workers", [0, 2])
def test_loader_resumes_in_the_middle_of_an_epoch(workers):
    ds = torch.arange(10)

    def loader():
        return ResumableLoader(
            ds, batch_size=2, sampler=EpochSampler(10, 8, seed=3), num_workers=workers
        )

    full = loader()
    full.sampler.set_epoch(1)
    expected = _indices(full)
    stopped = loader()
    stopped.sampler.set_epoch(1)
    it = iter(stopped)
    first = [next(it).tolist() for _ in range(3)]
    state = stopped.state_dict()
    assert state == {"epoch": 1, "batches": 3} and first == expected[:3]
    resumed = loader()
    resumed.load_state_dict(state)
    resumed.sampler.set_epoch(1)  # what Lightning does before the first batch
    assert _indices(resumed) == expected[3:]
    assert _indices(resumed) == expected  # the skip applies once
    # a state of a finished epoch does not shorten the next one
    nxt = loader()
    nxt.load_state_dict({"epoch": 1, "batches": 4})
    nxt.sampler.set_epoch(2)
    assert len(_indices(nxt)) == 4


# -------------------------------------------------------------------- resumed = uninterrupted
def test_resumed_run_ends_with_the_same_weights(toy_dataset, tmp_path):
    """Resume after the first of two epochs; both runs use the default (residual) output head.

    This was an xfail ("about 1e-4 away with the residual head"): with Lightning 2.6,
    ``ModelCheckpoint(save_last=True)`` rewrites last.ckpt only when a new best is saved, so the
    uninterrupted run's last.ckpt held epoch 0 and the test compared the wrong file (the paper
    head passed because its collapsed outputs leave the weights unchanged). last.ckpt now has its
    own callback, written every epoch."""
    extra = ["stage.max_epochs=2", "test_after_fit=false", "data.samples_per_epoch=6"]
    full_dir, part_dir = tmp_path / "full", tmp_path / "part"
    full = train(_cfg(full_dir, toy_dataset, "prednet", extra))
    assert full["last_checkpoint"] == "checkpoints/last.ckpt"
    assert torch.load(full_dir / full["last_checkpoint"], weights_only=False)["global_step"] == 6
    first = train(_cfg(part_dir, toy_dataset, "prednet", [*extra, "stage.max_epochs=1"]))
    assert first["epochs"] == 1
    after_one_epoch = _net_state(part_dir / first["last_checkpoint"])
    overrides = [f"resume={part_dir}", "stage.max_epochs=2"]
    resumed = train(compose_train(overrides), overrides=overrides)
    assert resumed["global_step"] == full["global_step"] == 6
    a = _net_state(full_dir / full["last_checkpoint"])
    b = _net_state(part_dir / resumed["last_checkpoint"])
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    assert any(not torch.equal(a[k], after_one_epoch[k]) for k in a)  # it did train on


@pytest.mark.parametrize(
    "name", ["SIGINT", "SIGTERM", pytest.param("SIGKILL", marks=pytest.mark.slow)]
)
def test_signal_mid_epoch_then_resume_equals_an_uninterrupted_run(
    reference, toy_dataset, tmp_path, name
):
    """A signal during step 5 of 9 (the second of three epochs), then the documented
    ``python -m dpocc.train resume=<run dir>``: the same weights, metrics.json and TensorBoard
    scalars as the uninterrupted run. SIGINT and SIGTERM stop after step 5 with
    interrupted.ckpt (exact only with the loader's position in the epoch); SIGKILL loses the
    epoch, which is trained again from last.ckpt, and TensorBoard hides what it had logged.

    SIGINT and SIGKILL run through the command line both times; SIGTERM in this process (the
    same code without Hydra's entry point), which keeps the test shorter."""
    run = tmp_path / "run"
    args = [*TINY, f"data.root={toy_dataset}", *_signal_at(4, name, tmp_path / "sent")]
    interrupted = run / "checkpoints" / "interrupted.ckpt"
    if name == "SIGTERM":
        with pytest.raises(TrainingInterrupted) as stop:
            train(compose_train([*args, f"run_dir={run}"]))
        assert (stop.value.signum, stop.value.step, stop.value.checkpoint) == (
            signal.SIGTERM,
            5,
            interrupted,
        )
    else:
        res = run_train_cli([*args, f"hydra.run.dir={run}"], tmp_path)
        assert res.returncode == {"SIGINT": 130, "SIGKILL": -9}[name], res.stderr[-3000:]
    if name == "SIGKILL":
        assert not interrupted.exists()
    else:
        assert torch.load(interrupted, weights_only=False)["global_step"] == 5
        assert not (run / "metrics.json").exists()
    if name == "SIGINT":
        assert (
            f"SIGINT: training stopped after step 5; {interrupted} written; resume with: "
            f"python -m dpocc.train resume={run}"
        ) in res.stderr
    if name == "SIGTERM":
        _resume(run)
    else:
        res = run_train_cli([f"resume={run}"], tmp_path, quiet=False)
        assert res.returncode == 0, res.stderr[-3000:]
        log = res.stdout + res.stderr
        assert "Restored all states" in log
        assert [line for line in log.splitlines() if WARNING.search(line)] == []  # quiet
    a = _net_state(reference / "checkpoints/last.ckpt")
    b = _net_state(run / "checkpoints/last.ckpt")
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    assert _results(run / "metrics.json") == _results(reference / "metrics.json")
    assert _scalars(run) == _scalars(reference)  # no step twice, none missing
    assert not interrupted.exists()  # superseded


@pytest.mark.parametrize("step", [5, 8])
def test_signal_in_the_last_step_of_an_epoch_resumes_from_last_ckpt(
    reference, toy_dataset, tmp_path, step
):
    """During step 6 (the last of epoch 2) the epoch finishes and its last.ckpt is the place to
    resume; during step 9, the last of the run, training is complete and the resume only tests
    (val results come from the checkpoint)."""
    run = tmp_path / "run"
    cfg = compose_train(
        [
            *TINY,
            f"data.root={toy_dataset}",
            f"run_dir={run}",
            *_signal_at(step, "SIGTERM", tmp_path / "sent"),
        ]
    )
    with pytest.raises(TrainingInterrupted) as stop:
        train(cfg)
    assert stop.value.step == step + 1 and stop.value.checkpoint is None
    assert not (run / "checkpoints" / "interrupted.ckpt").exists()
    last = torch.load(run / "checkpoints/last.ckpt", weights_only=False)
    assert last["global_step"] == step + 1
    assert not (run / "metrics.json").exists()  # stopped before the test
    _resume(run)
    assert _results(run / "metrics.json") == _results(reference / "metrics.json")
    assert _scalars(run) == _scalars(reference)


def test_a_crash_mid_epoch_resumes_from_last_ckpt_with_both_loggers(toy_dataset, tmp_path):
    """A crash in step 5 (like a kill -9, but in this process): the run resumes from last.ckpt
    and trains steps 4 and 5 again; TensorBoard and metrics.csv (logger=all) show each step
    once, as the uninterrupted run does. Lightning's CSVLogger would have deleted metrics.csv."""
    both = [*TINY, f"data.root={toy_dataset}", "logger=all"]
    train(compose_train([*both, f"run_dir={tmp_path / 'ref'}"]))
    run = tmp_path / "run"
    crash = [
        "+callbacks.crash._target_=signal_at.RaiseAt",
        "+callbacks.crash.step=4",
        f"+callbacks.crash.once={tmp_path / 'crashed'}",
    ]
    with pytest.raises(RuntimeError, match="RaiseAt: step 4"):
        train(compose_train([*both, f"run_dir={run}", *crash]))
    assert (run / "config.yaml").is_file()  # it had started: the directory stays
    logged = max(float(r["step"]) for r in _csv_rows(run / "csv/metrics.csv"))
    assert logged >= torch.load(run / "checkpoints/last.ckpt", weights_only=False)["global_step"]
    _resume(run)

    assert _csv_rows(run / "csv/metrics.csv") == _csv_rows(tmp_path / "ref/csv/metrics.csv")
    assert _scalars(run) == _scalars(tmp_path / "ref")
    a, b = (
        _net_state(tmp_path / "ref/checkpoints/last.ckpt"),
        _net_state(run / "checkpoints/last.ckpt"),
    )
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_a_second_signal_stops_at_once():
    stop = StopOnSignal(Path("unused"))
    stop._handle(signal.SIGINT, None)
    assert stop.signum == signal.SIGINT and not stop.stopping  # stops at the step's end
    with pytest.raises(KeyboardInterrupt):
        stop._handle(signal.SIGINT, None)


# ------------------------------------------------------------------ nothing overwritten on start
@pytest.fixture
def stopped_run(toy_dataset, tmp_path) -> Path:
    """A run stopped by SIGINT in its second epoch: interrupted.ckpt, last.ckpt, config.yaml."""
    run = tmp_path / "stopped"
    cfg = compose_train(
        [
            *TINY,
            f"data.root={toy_dataset}",
            f"run_dir={run}",
            *_signal_at(4, "SIGINT", tmp_path / "sent"),
        ]
    )
    with pytest.raises(TrainingInterrupted):
        train(cfg)
    return run


def _resume(run: Path, *extra: str) -> dict:
    overrides = [f"resume={run}", *extra]
    return train(compose_train(overrides), overrides=overrides)


@pytest.mark.parametrize(
    ("extra", "match"),
    [
        (
            ["model=double_prong"],
            r"model\._target_='dpocc\.models\.DoubleProng' \(the run has "
            r"'dpocc\.models\.PredNet'\), and \d+ more",
        ),
        (["loss.alpha=1"], r"loss\.alpha=1 \(the run has 10\.0\)"),
        (["stage=recursive"], r"stage\.extrap_start=5 \(the run has None\)"),
        (["data.samples_per_epoch=8"], r"data\.samples_per_epoch=8 \(the run has 6\)"),
    ],
)
def test_resume_refuses_an_override_that_contradicts_the_run(stopped_run, extra, match):
    before = _snapshot(stopped_run)
    with pytest.raises(ConfigError, match=r"contradicts the run's config\.yaml: " + match):
        _resume(stopped_run, *extra)
    assert _snapshot(stopped_run) == before


def test_resume_takes_everything_from_the_run_and_the_allowed_changes(stopped_run):
    same = ["model=prednet", *SMALL["prednet"], "threads=1"]  # as the run: accepted
    summary = _resume(stopped_run, "stage.max_epochs=4", *same)
    assert summary["model"] == "PredNet" and summary["epochs"] == 4
    saved = OmegaConf.load(stopped_run / "config.yaml")
    assert saved.stage.max_epochs == saved.trainer.max_epochs == 4
    assert saved.model.stack_sizes == [2, 8, 16] and saved.resume is None


def test_a_typo_in_the_checkpoint_or_the_run_is_refused(stopped_run):
    before = _snapshot(stopped_run)
    with pytest.raises(ConfigError, match=r"resume=.*lst\.ckpt: no such checkpoint file"):
        _resume(stopped_run / "checkpoints" / "lst.ckpt")
    with pytest.raises(ConfigError, match=r"resume=.*stoped: .* has no config\.yaml"):
        _resume(stopped_run.parent / "stoped")
    assert _snapshot(stopped_run) == before
    assert not (stopped_run.parent / "stoped").exists()


def test_a_start_that_fails_inside_fit_leaves_the_run_as_it_was(stopped_run):
    """A checkpoint that does not load fails after the loggers opened their files: the start
    removes what it added (a TensorBoard event file) and rewrote nothing."""
    bad = stopped_run / "checkpoints" / "broken.ckpt"
    bad.write_bytes(b"not a checkpoint")
    before = _snapshot(stopped_run)
    with pytest.raises(Exception, match=r"broken\.ckpt|zip|load"):
        _resume(bad)
    assert _snapshot(stopped_run) == before


def test_rerunning_into_a_run_directory_or_ckpt_path_is_refused(stopped_run, toy_dataset):
    before = _snapshot(stopped_run)
    cfg = compose_train([*TINY, f"data.root={toy_dataset}", f"run_dir={stopped_run}"])
    with pytest.raises(ConfigError, match=rf"run_dir={stopped_run} already holds a run .*resume="):
        train(cfg)
    for value in ("last", str(stopped_run / "checkpoints/last.ckpt")):
        cfg = compose_train(
            [
                *TINY,
                f"data.root={toy_dataset}",
                f"ckpt_path={value}",
                f"run_dir={stopped_run.parent / 'fresh'}",
            ]
        )
        with pytest.raises(ConfigError, match=r"ckpt_path=.*: resuming takes resume=<run dir>"):
            train(cfg)
    assert _snapshot(stopped_run) == before
    assert not (stopped_run.parent / "fresh").exists()


def test_a_finished_run_is_not_resumed_without_more_epochs(reference, tmp_path):
    before = _snapshot(reference)
    with pytest.raises(ConfigError, match=r"finished its 3 epochs .*stage\.max_epochs=<more"):
        _resume(reference)
    assert _snapshot(reference) == before


def test_a_failed_fresh_start_leaves_no_directory(toy_dataset, tmp_path):
    """Through Hydra, which creates the run directory (and its parents) before the task runs."""
    (tmp_path / "keep").mkdir()
    before = sorted(p.name for p in tmp_path.iterdir())
    run = tmp_path / "new" / "run"
    args = [
        *TINY,
        f"data.root={toy_dataset}",
        f"hydra.run.dir={run}",
        "+callbacks.crash._target_=signal_at.RaiseAt",
        "+callbacks.crash.step=0",
    ]
    res = run_train_cli(args, tmp_path)
    assert res.returncode != 0 and "RaiseAt: step 0" in res.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == before


# ---------------------------------------------------------------------- what a run leaves
def test_run_directory_and_metrics_json(reference):
    assert sorted(p.name for p in reference.iterdir()) == [
        "checkpoints",
        "config.yaml",
        "metrics.json",
        "overrides.yaml",
        "tb",
        "test_windows.npz",  # each test window's metrics (dpocc.paired)
    ]  # no .hydra/, no empty train.log
    metrics = _strict_json(reference / "metrics.json")  # NaN would be refused
    assert metrics["best_checkpoint"] and metrics["last_checkpoint"] == "checkpoints/last.ckpt"
    for key in ("best_checkpoint", "last_checkpoint"):
        assert (reference / metrics[key]).is_file(), key
    saved = (reference / "config.yaml").read_text()
    assert "dirpath: ${run_dir}/checkpoints" in saved  # the directory can move


def test_metrics_json_names_the_checkpoints_written_after_a_resume(reference, tmp_path):
    import shutil

    run = tmp_path / "copy"
    shutil.copytree(reference, run)  # moved: its config.yaml still finds its checkpoints
    summary = _resume(run, "stage.max_epochs=4", "test_after_fit=false")
    names = sorted(p.name for p in (run / "checkpoints").iterdir())
    assert "last-v1.ckpt" not in names and summary["last_checkpoint"] == "checkpoints/last.ckpt"
    assert (run / summary["best_checkpoint"]).is_file()
    assert torch.load(run / summary["last_checkpoint"], weights_only=False)["global_step"] == 12
    assert _strict_json(run / "metrics.json") == summary


def test_nan_metrics_are_written_as_null(toy_dataset, tmp_path, monkeypatch):
    import dpocc.train as train_module

    real = train_module.OccupancyForecaster.on_validation_epoch_end

    def with_nan(self):
        real(self)
        if "val" in self.results:
            self.results["val"]["mse"]["se"] = float("nan")

    monkeypatch.setattr(train_module.OccupancyForecaster, "on_validation_epoch_end", with_nan)
    summary = train(_cfg(tmp_path, toy_dataset, "prednet", ["test_after_fit=false"]))
    assert summary["val"]["mse"]["se"] is None
    assert _strict_json(tmp_path / "metrics.json")["val"]["mse"]["se"] is None


def test_pipeline_resumes_a_started_run_from_its_own_config(tmp_path, monkeypatch):
    import dpocc.pipeline as pipeline

    preset = tmp_path / "p.yaml"
    OmegaConf.save(
        {
            "name": "p",
            "out": str(tmp_path / "out"),
            "data_root": "d",
            "generate": [],
            "train": ["debug=fast"],
            "models": ["prednet"],
            "baselines": [],
        },
        preset,
    )
    commands = []
    monkeypatch.setattr(pipeline, "_run", lambda cmd, log=None: commands.append(cmd) or 0.0)
    pipe = Pipeline(str(preset))
    run = pipe.run_dir("prednet", "one_step")
    pipe.train("prednet", "one_step")
    assert "model=prednet" in commands[-1] and not any("resume=" in c for c in commands[-1])
    run.mkdir(parents=True)
    (run / "config.yaml").write_text("{}")
    pipe.train("prednet", "one_step")  # died before its first checkpoint: started again
    assert "model=prednet" in commands[-1] and not any("resume=" in c for c in commands[-1])
    (run / "checkpoints").mkdir()
    (run / "checkpoints" / "last.ckpt").write_text("")
    pipe.train("prednet", "one_step")
    assert commands[-1][-3:] == ["-m", "dpocc.train", f"resume={run}"]


# ---------------------------------------------------------------------------- a quiet log
def test_a_tiny_training_log_has_no_warning(reference):
    """The uninterrupted reference run, with warnings not filtered by the environment, prints
    the model summary, progress and metrics, and no warning (a resume's log is checked in
    test_signal_mid_epoch_then_resume_equals_an_uninterrupted_run)."""
    log = (reference.parent / "log.txt").read_text()
    assert "trainable parameters, 0 frozen" in log and "Testing" in log
    assert "FLOPs" not in log and "Total Flops" not in log
    assert [line for line in log.splitlines() if WARNING.search(line)] == []
