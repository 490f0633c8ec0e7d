"""A training run's directory and its one owner, :class:`RunDirectory`: the layout, the lock
that keeps a second process out, the refusals of a start or a resume, the config and summary it
commits, and its checkpoints. :mod:`dpocc.train` drives a run through it; :mod:`dpocc.evaluate`,
:mod:`dpocc.report`, :mod:`dpocc.sweeps`, :mod:`dpocc.labels` and :mod:`dpocc.pipeline` read the
layout through the names here.

::

    <run>/config.yaml         the resolved config (written after the first training step)
    <run>/overrides.yaml      the command line's overrides (what names the run in reports)
    <run>/checkpoints/        best-epochNNN.ckpt (by val/mse), last.ckpt, interrupted.ckpt
    <run>/tb/, <run>/csv/     TensorBoard events, CSV metrics (logger=all)
    <run>/metrics.json        the summary, written when the run finishes
    <run>/test_windows.npz    each test window's metrics (dpocc.paired), just before it
    <run>/eval/<split>_metrics.json, .csv, <split>_windows.npz   python -m dpocc.evaluate <run>
    <run>/.lock               held while a process trains in the run (:class:`RunLock`)

The checkpoint callbacks' folder and file names are config values
(``dpocc/conf/callbacks/default.yaml``: ``${run_dir}/checkpoints``, ``last``, ``interrupted``).

Guarantees:

- **One writer.** A fresh start and a resume take :class:`RunLock` (an exclusive ``flock`` of
  ``<run>/.lock``, taken without waiting) before they look at the directory; a second process
  is refused in one line naming the directory and the pid, host and start time of the holder.
  The kernel drops the lock when its process dies, however it dies, so a lock file left by a
  dead process is simply taken over. Under DDP only the primary process (rank 0) locks.
- **A start leaves no trace when it fails** (:class:`StartGuard`): before the first training
  step, whatever the start added is removed again.
- **A run that died before its first checkpoint** (``config.yaml``, ``tb/`` but no checkpoint
  and no ``metrics.json``) holds nothing to resume: a fresh start into it says so and starts
  again in place.
- **Resume uses intact checkpoints only**: the newest of ``last.ckpt`` and ``interrupted.ckpt``,
  each checked against the checksum of its tensors; when one is corrupt or truncated the resume
  is refused, naming it and the newest intact checkpoint of the run, to be passed as
  ``resume=<that file>`` (never taken silently).
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import socket
import sys
import time
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from dpocc.atomic import StorageError, storage_errors, write_text
from dpocc.checkpoints import CheckpointError, read_checkpoint
from dpocc.commands import resume_command
from dpocc.errors import ConfigError, DpoccError

__all__ = [
    "CHECKPOINTS",
    "CONFIG",
    "EVAL",
    "INTERRUPTED",
    "LAST",
    "LOCK",
    "METRICS",
    "OVERRIDES",
    "RUN_FILES",
    "RunDirectory",
    "RunLock",
    "RunLocked",
    "StartGuard",
    "checkpoint_step",
    "eval_metrics",
    "find_checkpoint",
    "json_text",
    "relocate",
    "run_dir_of",
    "write_atomic",
]

CONFIG = "config.yaml"
OVERRIDES = "overrides.yaml"
METRICS = "metrics.json"
CHECKPOINTS = "checkpoints"
LAST = "last.ckpt"
INTERRUPTED = "interrupted.ckpt"
EVAL = "eval"
LOCK = ".lock"
# What makes a directory hold a run (a new run is refused there).
RUN_FILES = (CONFIG, OVERRIDES, CHECKPOINTS, "tb", "csv", METRICS)


def relocate(value: Any, old: str, new: str) -> Any:
    """``value`` (strings, nested in dicts, as keys too, and lists) with every path that is
    ``old`` or inside it rewritten to start with ``new``: a run directory that moved, or the
    ``${run_dir}`` interpolation that ``config.yaml`` writes for paths inside the run."""
    if isinstance(value, str) and (value == old or value.startswith(old + os.sep)):
        return new + value[len(old) :]
    if isinstance(value, dict):
        return {relocate(k, old, new): relocate(v, old, new) for k, v in value.items()}
    if isinstance(value, list):
        return [relocate(v, old, new) for v in value]
    return value


def write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` whole or not at all (:func:`dpocc.atomic.write_text`): a file
    the run commits. A full or read-only disk is one line that says the run's checkpoints are
    intact and gives the command that resumes it."""
    try:
        write_text(path, text)
    except StorageError as err:
        raise StorageError(
            path,
            err.reason,
            f"{err.survived.split(';')[0]}; the run's checkpoints are intact; make room, then "
            f"resume with: {resume_command(path.parent)}",
            err.errno,
        ) from err


def json_text(value: Any, indent: int = 2, _level: int = 0) -> str:
    """``value`` as strict JSON (NaN refused) for people to read: objects one key per line,
    lists of plain values on one line (a per-step list is one line, not 15)."""
    pad, inner = " " * (indent * _level), " " * (indent * (_level + 1))
    if isinstance(value, dict) and value:
        items = [
            f"{inner}{json.dumps(str(k))}: {json_text(v, indent, _level + 1)}"
            for k, v in value.items()
        ]
        return "{\n" + ",\n".join(items) + f"\n{pad}}}"
    if isinstance(value, list | tuple) and any(isinstance(v, dict | list | tuple) for v in value):
        items = [f"{inner}{json_text(v, indent, _level + 1)}" for v in value]
        return "[\n" + ",\n".join(items) + f"\n{pad}]"
    return json.dumps(value, allow_nan=False)


def eval_metrics(run_dir: str | Path, split: str = "test") -> Path:
    """``<run>/eval/<split>_metrics.json``, written by ``python -m dpocc.evaluate <run>``."""
    return Path(run_dir) / EVAL / f"{split}_metrics.json"


def find_checkpoint(run_dir: str | Path, which: str = "best") -> Path:
    """Resolve ``best``, ``last`` or a path to a checkpoint file of ``run_dir``.

    ``best`` is the ``best_checkpoint`` that ``metrics.json`` names, else the newest
    ``best-*.ckpt``, else ``last.ckpt``.
    """
    run_dir = Path(run_dir)
    if which not in ("best", "last"):
        path = Path(which)
        if not path.is_file():
            raise FileNotFoundError(f"--checkpoint {path}: no such file")
        return path
    ckpt_dir = run_dir / CHECKPOINTS
    if which == "best":
        metrics = run_dir / METRICS
        if metrics.is_file():
            best = json.loads(metrics.read_text()).get("best_checkpoint")
            if best and (run_dir / best).is_file():  # relative to the run (absolute before)
                return run_dir / best
        candidates = sorted(ckpt_dir.glob("best-*.ckpt"))
        if candidates:
            return candidates[-1]
    last = ckpt_dir / LAST
    if last.is_file():
        return last
    raise FileNotFoundError(f"{run_dir}: no {which} checkpoint under {ckpt_dir}")


def run_dir_of(resume: str | Path) -> Path:
    """The run directory of ``resume``: the directory itself, or for a checkpoint file
    ``<run>/checkpoints/<name>.ckpt``, ``<run>``."""
    path = Path(resume).expanduser().absolute()
    if path.suffix == ".ckpt":
        return path.parent.parent
    return path


def checkpoint_step(path: Path) -> int:
    """The global step a Lightning checkpoint was written at (its checksum verified).

    Raises:
        CheckpointError: the file is corrupt, truncated or refused.
    """
    return int(read_checkpoint(path, mmap=True)["global_step"])


class RunLocked(DpoccError):
    """Another process holds the run directory's lock."""


def _primary_process() -> bool:
    """Rank 0 of a distributed run, or a plain process (the launchers' rank variables)."""
    ranks = ("RANK", "LOCAL_RANK", "NODE_RANK", "SLURM_PROCID")
    return all(os.environ.get(name, "0") == "0" for name in ranks)


class RunLock:
    """An exclusive lock of a run directory: ``flock`` of ``<run>/.lock``, taken at once or
    refused (:class:`RunLocked`, naming the holder that the file records: pid, host, start
    time). Released by :meth:`release`, or by the kernel when the process ends in any way, so a
    lock file left behind by a dead process is taken over. Works where ``flock`` does: local
    file systems, and NFS (Linux emulates ``flock`` there with POSIX locks).
    """

    def __init__(self, run_dir: Path) -> None:
        self.run_dir = Path(run_dir)
        self.path = self.run_dir / LOCK
        self._fd: int | None = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def acquire(self) -> RunLock:
        if self._fd is not None:
            return self
        while True:
            with storage_errors(self.path, "nothing was written"):  # full or read-only disk
                self.run_dir.mkdir(parents=True, exist_ok=True)
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = os.read(fd, 4096).decode(errors="replace")
                os.close(fd)
                raise RunLocked(
                    f"{self.run_dir}: another process is writing this run ({_holder(holder)}); "
                    "wait for it to end or stop it, then try again"
                ) from None
            try:
                same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)  # removed by its previous holder while we locked it: lock the new file
        record = {"pid": os.getpid(), "host": socket.gethostname(), "since": time.time()}
        os.ftruncate(fd, 0)
        os.pwrite(fd, json.dumps(record).encode(), 0)
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is None:
            return
        try:
            if self.path.exists() and os.stat(self.path).st_ino == os.fstat(self._fd).st_ino:
                self.path.unlink()
        finally:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> RunLock:
        return self.acquire()

    def __exit__(self, *exc: Any) -> None:
        self.release()


def _holder(text: str) -> str:
    try:
        rec = json.loads(text)
        since = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(float(rec["since"])))
        return f"pid {rec['pid']} on {rec['host']}, since {since}"
    except (ValueError, KeyError, TypeError):
        return "a process that has not written its pid yet"


def _tree(root: Path) -> set[Path]:
    return set(root.rglob("*")) if root.is_dir() else set()


class StartGuard:
    """Remember what a run directory holds before a start; :meth:`discard` removes everything
    the start added: files, then the folders left empty, then the run directory and its parents
    if the start made them.

    Args:
        run_dir: the run directory.
        made_after_ns: under Hydra, which makes the run directory and its parents before the task
            runs, the time this process started: an empty run directory made after it, and its
            parents made after it, count as made by this start (so would an empty folder the
            user made in that second). None: only folders missing now count.
    """

    def __init__(self, run_dir: Path, made_after_ns: int | None = None) -> None:
        self.run_dir = run_dir
        chain = (run_dir, *run_dir.parents)
        self.made = [p for p in chain if not p.exists()]
        if made_after_ns is not None and run_dir.is_dir() and not any(run_dir.iterdir()):
            for folder in chain:
                if not folder.exists():
                    continue
                if folder.stat().st_ctime_ns < made_after_ns:
                    break
                self.made.append(folder)
        self.before = _tree(run_dir)

    def discard(self) -> None:
        added = _tree(self.run_dir) - self.before
        for path in sorted(added, key=lambda p: len(p.parts), reverse=True):
            try:
                if path.is_dir() and not path.is_symlink():
                    path.rmdir()
                else:
                    path.unlink()
            except OSError:
                pass  # not empty: it holds something this start did not add
        for folder in sorted(self.made, key=lambda p: len(p.parts), reverse=True):
            try:
                folder.rmdir()
            except FileNotFoundError:
                continue
            except OSError:
                break  # not empty: it holds something else


class RunDirectory:
    """The one owner of a training run's directory (see the module docstring).

    Args:
        path: the run directory (made absolute).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path).expanduser().absolute()
        self.checkpoints = self.path / CHECKPOINTS
        self._lock = RunLock(self.path)

    def __repr__(self) -> str:
        return f"RunDirectory({str(self.path)!r})"

    # ------------------------------------------------------------------ the lock
    def lock(self) -> None:
        """Take the run's lock (rank 0 only; a no-op in other ranks of a distributed run).

        Raises:
            RunLocked: another process holds it.
        """
        if _primary_process():
            self._lock.acquire()

    def unlock(self) -> None:
        self._lock.release()

    # ------------------------------------------------------------------ what it holds
    def run_files(self) -> list[str]:
        """The names of :data:`RUN_FILES` present: a run's traces."""
        return [name for name in RUN_FILES if (self.path / name).exists()]

    def checkpoint_files(self) -> list[Path]:
        return sorted(self.checkpoints.glob("*.ckpt")) if self.checkpoints.is_dir() else []

    def finished(self) -> bool:
        return (self.path / METRICS).is_file()

    def died_before_checkpoint(self) -> bool:
        """A run started here (some of :data:`RUN_FILES`) but saved no checkpoint and did not
        finish: nothing of it can be resumed."""
        return bool(self.run_files()) and not self.finished() and not self.checkpoint_files()

    # ------------------------------------------------------------------ refusals
    def prepare_fresh_start(self) -> None:
        """Before a fresh start: refuse a directory that holds a run (resume it instead); clear
        one whose run died before its first checkpoint, saying so.

        Raises:
            ConfigError: the directory holds a run with a checkpoint or a summary.
        """
        found = self.run_files()
        if not found:
            return
        if self.died_before_checkpoint():
            print(
                f"{self.path}: the run there died before its first checkpoint "
                f"({', '.join(found)}, nothing to resume): starting it again in place",
                file=sys.stderr,
                flush=True,
            )
            for name in found:
                target = self.path / name
                if target.is_dir() and not target.is_symlink():
                    shutil.rmtree(target)
                else:
                    target.unlink()
            return
        raise ConfigError(
            f"run_dir={self.path} already holds a run ({', '.join(found)}): resume it with "
            f"resume={self.path}, or choose another directory"
        )

    def refuse_finished(self, max_epochs: int, resume: str) -> None:
        """Refuse to resume a run that has trained all of its ``max_epochs``."""
        if not self.finished():
            return
        epochs = json.loads((self.path / METRICS).read_text()).get("epochs", 0)
        if epochs >= int(max_epochs):
            raise ConfigError(
                f"resume={resume}: the run has finished its {epochs} epochs (metrics.json); to "
                f"train it further, resume with stage.max_epochs=<more than {epochs}>"
            )

    # ------------------------------------------------------------------ checkpoints
    def resume_checkpoint(self, resume: str | Path) -> Path:
        """The checkpoint to resume from: the file ``resume`` names, or in the run directory the
        newest (highest global step) of ``checkpoints/interrupted.ckpt`` and
        ``checkpoints/last*.ckpt``; every candidate is read and its checksum verified.

        Raises:
            ConfigError: no such file, or no checkpoint in the run.
            CheckpointError: a candidate is corrupt or truncated: the line names it and the
                newest intact checkpoint of the run (or says none is left).
        """
        path = Path(resume).expanduser().absolute()
        if path.suffix == ".ckpt":
            if not path.is_file():
                raise ConfigError(f"resume={resume}: no such checkpoint file")
            if path.parent.name != CHECKPOINTS:
                raise ConfigError(
                    f"resume={resume}: a checkpoint to resume must be in a run's checkpoints/ "
                    "folder"
                )
            checkpoint_step(path)  # verified
            return path
        found = [p for p in self.checkpoint_files() if p.name.startswith(("last", "interrupted"))]
        if not found:
            if self.died_before_checkpoint():
                raise ConfigError(
                    f"resume={resume}: the run died before its first checkpoint, so there is "
                    "nothing to resume; start it again with its own command into the same "
                    "directory (it restarts in place)"
                )
            raise ConfigError(
                f"resume={resume}: no checkpoint to resume ({self.checkpoints}/last.ckpt or "
                "interrupted.ckpt)"
            )
        steps: dict[Path, int] = {}
        for p in found:
            try:
                steps[p] = checkpoint_step(p)
            except CheckpointError as err:
                raise CheckpointError(f"resume={resume}: {err}; {self._intact_hint()}") from err
        return max(found, key=lambda p: (steps[p], p.stat().st_mtime_ns))

    def newest_intact(self) -> tuple[Path, int] | None:
        """The checkpoint of the run with the highest global step among those that read and
        verify, with that step; None when none does."""
        best: tuple[Path, int] | None = None
        for p in self.checkpoint_files():
            try:
                step = checkpoint_step(p)
            except CheckpointError:
                continue
            if best is None or step > best[1]:
                best = (p, step)
        return best

    def _intact_hint(self) -> str:
        intact = self.newest_intact()
        if intact is None:
            return f"no intact checkpoint is left in {self.checkpoints}"
        return (
            f"the newest intact checkpoint is {intact[0]} (step {intact[1]}): to resume from "
            f"it, pass resume={intact[0]}"
        )

    # ------------------------------------------------------------------ what a run commits
    def write_config(self, cfg: DictConfig, overrides: list[str] | None) -> None:
        """``config.yaml``: the resolved config, with paths inside the run as ``${run_dir}/...``
        so that the directory can move. ``overrides.yaml``: the overrides the run was started
        with (reports name runs by them), written by a fresh run only (``overrides`` None: a
        resume keeps the file). Both atomically."""
        saved = OmegaConf.to_container(cfg, resolve=True)
        here = str(self.path)
        saved = {k: relocate(v, here, "${run_dir}") for k, v in saved.items() if k != "run_dir"}
        saved = {"run_dir": here, **saved, "resume": None}
        if overrides is not None:
            text = OmegaConf.to_yaml(OmegaConf.create(overrides))
            write_atomic(self.path / OVERRIDES, text)
        write_atomic(self.path / CONFIG, OmegaConf.to_yaml(OmegaConf.create(saved)))

    def write_summary(self, summary: dict[str, Any]) -> None:
        """``metrics.json`` (atomically): written last, it marks the run finished. Strict JSON
        (no NaN), objects indented, lists of numbers on one line each."""
        write_atomic(self.path / METRICS, json_text(summary))
