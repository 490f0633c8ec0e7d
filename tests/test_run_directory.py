"""The run directory's owner: checksummed checkpoints, resume from intact ones only, one writer
per run (the lock), and a run that died before its first checkpoint started again in place."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from dpocc import rundir
from dpocc.checkpoints import (
    CHECKSUM_KEY,
    AtomicCheckpointIO,
    CheckpointError,
    read_checkpoint,
    tensor_digest,
)
from dpocc.errors import ConfigError
from dpocc.rundir import RunDirectory, RunLock, RunLocked

ONES = torch.full((256,), 1.5)  # float32 1.5: bytes 00 00 c0 3f, easy to find in the file


def _save(path: Path, step: int, weight: torch.Tensor = ONES) -> Path:
    ckpt = {"global_step": step, "state_dict": {"net.w": weight.clone()}, "epoch": 0}
    AtomicCheckpointIO().save_checkpoint(ckpt, path)
    return path


def _flip_inside_tensor(path: Path) -> None:
    data = bytearray(path.read_bytes())
    at = data.find(b"\x00\x00\xc0\x3f" * 8)
    assert at > 0, "the tensor's bytes are stored as they are"
    data[at + 6 : at + 22] = bytes(b ^ 0xFF for b in data[at + 6 : at + 22])  # 16 bytes
    path.write_bytes(bytes(data))


def test_the_digest_covers_values_places_dtypes_and_shapes():
    base = {"a": torch.arange(4.0), "b": [torch.zeros(2, 2)]}
    ref = tensor_digest(base)
    assert ref["tensors"] == 2 and ref == tensor_digest({"b": [torch.zeros(2, 2)], **base})
    changed = [
        {"a": torch.tensor([0.0, 1.0, 2.0, 3.5]), "b": [torch.zeros(2, 2)]},  # a value
        {"c": torch.arange(4.0), "b": [torch.zeros(2, 2)]},  # a place
        {"a": torch.arange(4.0).double(), "b": [torch.zeros(2, 2)]},  # a dtype
        {"a": torch.arange(4.0), "b": [torch.zeros(4)]},  # a shape
    ]
    for other in changed:
        assert tensor_digest(other) != ref
    assert tensor_digest({**base, CHECKSUM_KEY: {"sha256": "x"}}) == ref  # the key left out


def test_a_saved_checkpoint_verifies_and_flipped_bytes_are_refused(tmp_path):
    path = _save(tmp_path / "last.ckpt", 7)
    assert read_checkpoint(path)[CHECKSUM_KEY]["tensors"] == 1
    torch.save(torch.load(path, weights_only=True), tmp_path / "plain.ckpt")  # still loads
    _flip_inside_tensor(path)
    unchecked = read_checkpoint(path, verify=False)  # what torch alone would load: silently
    assert not torch.equal(unchecked["state_dict"]["net.w"], ONES)
    with pytest.raises(CheckpointError, match=r"last\.ckpt: corrupt: its tensors do not match"):
        read_checkpoint(path)


def test_a_failed_save_leaves_no_temporary_file_and_the_old_checkpoint(tmp_path, monkeypatch):
    path = _save(tmp_path / "last.ckpt", 1)
    before = path.read_bytes()

    def full(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(torch, "save", full)
    from dpocc.atomic import StorageError

    with pytest.raises(StorageError, match="no space left on device") as err:
        _save(path, 2)
    assert path.read_bytes() == before and list(tmp_path.iterdir()) == [path]
    assert "the checkpoint was not written" in str(err.value)


def _run_with(tmp_path: Path) -> tuple[RunDirectory, Path]:
    run = RunDirectory(tmp_path / "run")
    ckpts = run.checkpoints
    ckpts.mkdir(parents=True)
    (run.path / rundir.CONFIG).write_text("seed: 0\n")
    _save(ckpts / "best-epoch001.ckpt", 64)
    _save(ckpts / "best-epoch003.ckpt", 128)
    _save(ckpts / "last.ckpt", 160)
    return run, ckpts


def test_resume_takes_the_newest_and_names_the_newest_intact_when_one_is_corrupt(tmp_path):
    run, ckpts = _run_with(tmp_path)
    _save(ckpts / "interrupted.ckpt", 170)
    assert run.resume_checkpoint(run.path) == ckpts / "interrupted.ckpt"
    _flip_inside_tensor(ckpts / "interrupted.ckpt")
    (ckpts / "last.ckpt").write_bytes((ckpts / "last.ckpt").read_bytes()[:300])  # truncated
    with pytest.raises(CheckpointError) as err:
        run.resume_checkpoint(run.path)
    line = str(err.value)
    assert "\n" not in line and ("interrupted.ckpt" in line or "last.ckpt" in line)
    assert f"the newest intact checkpoint is {ckpts / 'best-epoch003.ckpt'} (step 128)" in line
    assert run.resume_checkpoint(ckpts / "best-epoch003.ckpt") == ckpts / "best-epoch003.ckpt"
    for p in ckpts.glob("best-*"):
        _flip_inside_tensor(p)
    with pytest.raises(CheckpointError, match="no intact checkpoint is left"):
        run.resume_checkpoint(run.path)
    with pytest.raises(CheckpointError, match="corrupt"):
        run.resume_checkpoint(ckpts / "best-epoch003.ckpt")  # named explicitly: checked too


_HOLD = """
import sys, time
from dpocc.rundir import RunLock
lock = RunLock(sys.argv[1]).acquire()
print("held", flush=True)
time.sleep(60)
"""


def test_a_second_process_is_refused_naming_the_holder(tmp_path):
    holder = subprocess.Popen(
        [sys.executable, "-c", _HOLD, str(tmp_path / "run")], stdout=subprocess.PIPE, text=True
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(RunLocked) as err:
            RunLock(tmp_path / "run").acquire()
        line = str(err.value)
        assert str(tmp_path / "run") in line and f"pid {holder.pid} on " in line
        assert "\n" not in line
    finally:
        holder.kill()
        holder.wait()
    # the kernel dropped the dead holder's lock: its file is left, and taken over
    assert json.loads((tmp_path / "run" / rundir.LOCK).read_text())["pid"] == holder.pid
    with RunLock(tmp_path / "run") as lock:
        assert lock.held
        assert json.loads(lock.path.read_text())["pid"] == os.getpid()
    assert not (tmp_path / "run" / rundir.LOCK).exists()  # released and removed


def test_a_lock_file_written_by_no_living_process_is_taken(tmp_path):
    (tmp_path / "run").mkdir()
    stale = {"pid": 999999, "host": "elsewhere", "since": time.time() - 3600}
    (tmp_path / "run" / rundir.LOCK).write_text(json.dumps(stale))
    with RunLock(tmp_path / "run"):
        pass


def test_a_run_that_died_before_its_first_checkpoint_starts_again_in_place(tmp_path, capsys):
    run = RunDirectory(tmp_path / "run")
    (run.path / "tb").mkdir(parents=True)
    (run.path / "tb" / "events.out").write_text("x")
    (run.path / rundir.CONFIG).write_text("seed: 0\n")
    run.checkpoints.mkdir()
    (run.checkpoints / ".last.ckpt.tmp").write_text("partial")
    assert run.died_before_checkpoint()
    with pytest.raises(ConfigError, match="died before its first checkpoint, so there is nothing"):
        run.resume_checkpoint(run.path)
    run.prepare_fresh_start()
    assert "starting it again in place" in capsys.readouterr().err
    assert run.run_files() == []
    run2, _ = _run_with(tmp_path / "other")
    with pytest.raises(ConfigError, match="already holds a run"):
        run2.prepare_fresh_start()


def test_train_is_refused_while_another_process_holds_the_run(tmp_path, toy_dataset):
    from test_train import _cfg

    from dpocc.train import train

    run = tmp_path / "run"
    holder = subprocess.Popen(
        [sys.executable, "-c", _HOLD, str(run)], stdout=subprocess.PIPE, text=True
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(RunLocked, match=f"pid {holder.pid} "):
            train(_cfg(run, toy_dataset, "prednet"))
        assert sorted(p.name for p in run.iterdir()) == [rundir.LOCK]  # nothing else written
    finally:
        holder.kill()
        holder.wait()


def test_resume_command_survives_the_shell_and_hydra(tmp_path):
    import shlex

    from hydra.core.override_parser.overrides_parser import OverridesParser

    from dpocc.commands import resume_command

    parser = OverridesParser.create()
    for run in [
        tmp_path / "plain_run",
        tmp_path / "0_loss.alpha=1,model=prednet",
        tmp_path / "it's",
    ]:
        words = shlex.split(resume_command(run))
        assert words[:3] == ["python", "-m", "dpocc.train"] and len(words) == 4
        override = parser.parse_override(words[3])
        assert override.key_or_group == "resume" and override.value() == str(run)
    assert (
        resume_command(tmp_path / "plain_run")
        == f"python -m dpocc.train resume={tmp_path}/plain_run"
    )


def test_a_sweep_run_again_keeps_finished_jobs_resumes_the_stopped_one_starts_the_rest(
    toy_dataset, tmp_path
):
    from test_resume import TINY
    from toydata import run_train_cli

    sweep = tmp_path / "sweep"
    args = ["-m", *TINY, "loss.alpha=1,10,100", f"data.root={toy_dataset}"]
    args += [f"hydra.sweep.dir={sweep}", "+callbacks.signal._target_=signal_at.SignalAt"]
    args += ["+callbacks.signal.step=4", "+callbacks.signal.signal=SIGINT"]
    args += ["+callbacks.signal.once=sent", "+callbacks.signal.job=1"]  # in tmp_path
    first = run_train_cli(args, tmp_path)
    assert first.returncode == 130, first.stderr[-3000:]
    assert f"continue the sweep with the same command and hydra.sweep.dir={sweep}" in first.stderr
    jobs = sorted(p for p in sweep.iterdir() if p.is_dir())
    assert len(jobs) == 2  # job 2 never began
    done = jobs[0] / rundir.METRICS
    kept = (done.read_bytes(), done.stat().st_mtime_ns)
    assert (jobs[1] / "checkpoints" / "interrupted.ckpt").is_file()
    assert not (jobs[1] / rundir.METRICS).exists()
    again = run_train_cli(args, tmp_path)
    assert again.returncode == 0, again.stderr[-3000:]
    assert f"{jobs[0]}: finished already (metrics.json): kept" in again.stdout
    assert f"{jobs[1]}: resuming the interrupted job" in again.stdout
    jobs = sorted(p for p in sweep.iterdir() if p.is_dir())
    assert [j.name for j in jobs] == ["0_loss.alpha=1", "1_loss.alpha=10", "2_loss.alpha=100"]
    assert all((j / rundir.METRICS).is_file() for j in jobs)
    assert (done.read_bytes(), done.stat().st_mtime_ns) == kept
    steps = [json.loads((j / rundir.METRICS).read_text())["global_step"] for j in jobs]
    assert steps == [steps[0]] * 3  # the resumed job trained its epochs to the end, once


def test_a_full_disk_while_saving_a_checkpoint_is_one_line_and_resume_continues(
    tmp_path, toy_dataset, monkeypatch
):
    import errno

    from test_train import _cfg

    import dpocc.checkpoints as checkpoints
    from dpocc.atomic import StorageError
    from dpocc.train import train

    run = tmp_path / "run"
    real_save, calls = torch.save, []

    def full_on_the_third(obj, f, *args, **kwargs):
        calls.append(1)
        if len(calls) == 3:
            f.write(b"partial")
            raise OSError(errno.ENOSPC, "No space left on device")
        return real_save(obj, f, *args, **kwargs)

    monkeypatch.setattr(checkpoints.torch, "save", full_on_the_third)
    cfg = _cfg(run, toy_dataset, "prednet", ["stage.max_epochs=3", "test_after_fit=false"])
    with pytest.raises(StorageError) as err:
        train(cfg)
    line = str(err.value)
    assert "\n" not in line and "no space left on device" in line
    assert f"resume with: python -m dpocc.train resume={run}" in line
    assert not list(run.rglob("*.tmp")) and not (run / rundir.LOCK).exists()
    survived = sorted(p.name for p in (run / rundir.CHECKPOINTS).glob("*.ckpt"))
    assert survived and all(read_checkpoint(run / "checkpoints" / n) for n in survived)
    monkeypatch.setattr(checkpoints.torch, "save", real_save)  # space made
    from test_train import compose_train

    summary = train(compose_train([f"resume={run}"]))
    assert summary["epochs"] == 3 and (run / rundir.METRICS).is_file()


def test_a_full_disk_while_committing_the_summary_is_one_line(tmp_path, monkeypatch):
    import errno

    import dpocc.atomic as atomic
    from dpocc.atomic import StorageError

    run = RunDirectory(tmp_path / "run")
    run.path.mkdir()
    real_open = open

    def full(path, mode="r", *args, **kwargs):
        if "w" in mode:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real_open(path, mode, *args, **kwargs)

    monkeypatch.setattr(atomic, "open", full, raising=False)
    with pytest.raises(StorageError) as err:
        run.write_summary({"epochs": 1})
    assert str(err.value) == (
        f"{run.path / rundir.METRICS}: no space left on device; no metrics.json is written, no "
        "temporary file is left; the run's checkpoints are intact; make room, then resume with: "
        f"python -m dpocc.train resume={run.path}"
    )
    assert list(run.path.iterdir()) == []


def test_metrics_json_is_strict_and_short_and_a_finished_run_says_where_it_is(tmp_path, capsys):
    from dpocc.train import finished_line

    summary = {
        "model": "PredNet",
        "stage": "one_step",
        "epochs": 3,
        "global_step": 9,
        "stopped_by": "early_stopping",
        "val": {"mse": {"mean": 0.0123456, "per_step": [0.1] * 15}},
        "test": {"mse": {"mean": 0.02}, "dynamic_mse": {"mean": 0.003}, "is": {"mean": 2.5}},
    }
    run = RunDirectory(tmp_path)
    run.write_summary(summary)
    text = (tmp_path / rundir.METRICS).read_text()
    assert json.loads(text) == summary and len(text.splitlines()) == 24  # by hand: 1 per key
    with pytest.raises(ValueError):
        run.write_summary({"val": float("nan")})
    assert finished_line(tmp_path, summary) == (
        f"finished {tmp_path}: PredNet one_step, 3 epochs, 9 steps (stopped by early_stopping); "
        f"val mse 0.01235; test mse 0.02, dynamic mse 0.003, is 2.5; all in "
        f"{tmp_path / rundir.METRICS}"
    )


def test_a_truncated_shard_is_found_before_the_first_step(tmp_path, toy_dataset):
    import shutil

    from test_train import _cfg

    from dpocc.shards import ShardError
    from dpocc.train import train

    data = tmp_path / "data"
    shutil.copytree(toy_dataset, data)
    shard = sorted(data.glob("segments/*/masses.npy"))[-1]
    shard.write_bytes(shard.read_bytes()[:1000])
    with pytest.raises(ShardError) as err:
        train(_cfg(tmp_path / "run", data, "prednet"))
    assert str(err.value).startswith(f"{shard}: truncated: 1000 bytes, the manifest records ")
    assert f"python -m dpocc.shards verify {data}" in str(err.value)
    assert not (tmp_path / "run").exists()  # nothing written


def test_an_override_the_module_logs_is_not_logged_twice(tmp_path, toy_dataset):
    from omegaconf import OmegaConf
    from test_train import _cfg

    from dpocc.train import train

    extra = ["logger=csv", "loss.alpha=3", "test_after_fit=false"]
    train(_cfg(tmp_path, toy_dataset, "prednet", extra), overrides=["loss.alpha=3", "seed=4"])
    hparams = OmegaConf.load(tmp_path / "csv" / "hparams.yaml")
    assert hparams.alpha == 3.0 and "loss.alpha" not in hparams and hparams.seed == 4.0


def test_a_run_directory_on_a_read_only_disk_is_one_line(tmp_path, monkeypatch):
    import errno

    from dpocc.atomic import StorageError

    real_open = os.open

    def read_only(path, *args, **kwargs):
        if str(path).endswith(rundir.LOCK):
            raise OSError(errno.EROFS, "Read-only file system", str(path))
        return real_open(path, *args, **kwargs)

    monkeypatch.setattr(os, "open", read_only)
    with pytest.raises(StorageError) as err:
        RunLock(tmp_path / "run").acquire()
    assert str(err.value).startswith(
        f"{tmp_path / 'run' / rundir.LOCK}: the directory is read-only"
    )
    assert "nothing was written" in str(err.value) and "\n" not in str(err.value)
