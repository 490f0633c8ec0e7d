"""Interrupting, resuming and protecting a training run directory (used by :mod:`dpocc.train`).

A run directory is written by the run that trains in it and by nothing else:

- a start that fails before the first training step leaves the directory as it was
  (:class:`StartGuard` removes whatever it created, files that existed are never written before
  that step), and ``config.yaml`` is written when the first step has finished;
- SIGINT (Ctrl-C) or SIGTERM stops training at the next step boundary and writes
  ``checkpoints/interrupted.ckpt`` (:class:`StopOnSignal`), every checkpoint file is replaced
  atomically (:class:`AtomicCheckpointIO`), so a kill -9 leaves the previous one intact;
- ``resume=<run dir>`` takes every setting from the run's ``config.yaml`` and refuses an override
  that contradicts it (:func:`resume_config`), and resumes from the newest checkpoint
  (:func:`resume_checkpoint`); the loggers hide or drop what the stopped run logged after that
  checkpoint, so no step appears twice.
"""

from __future__ import annotations

import csv
import os
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import lightning as L
import torch
from lightning.fabric.plugins.io.torch_io import TorchCheckpointIO
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.loggers import CSVLogger
from lightning.pytorch.loggers.csv_logs import ExperimentWriter
from lightning.pytorch.loggers.logger import rank_zero_experiment
from omegaconf import DictConfig, OmegaConf

from dpocc import rundir
from dpocc.checkpoints import read_checkpoint
from dpocc.errors import ConfigError

__all__ = [
    "CHANGEABLE_ON_RESUME",
    "AtomicCheckpointIO",
    "FollowMovedRun",
    "ResumableCSVLogger",
    "RunStarted",
    "StartGuard",
    "StopOnSignal",
    "TrainingInterrupted",
    "checkpoint_step",
    "resume_checkpoint",
    "resume_config",
    "run_dir_of",
]

# What a run writes into its directory; a directory holding any of them holds a run.
# Settings a resume may change: how long to train and how this machine runs it. Everything else
# comes from the run's config.yaml.
CHANGEABLE_ON_RESUME = (
    "stage.max_epochs",
    "trainer.max_epochs",
    "test_after_fit",
    "threads",
    "data.num_workers",
    "data.pin_memory",
    "callbacks.progress",
)
# Values a network derives from the data when they are null (validate_config fills them in).
_DERIVED_WHEN_NULL = ("model.height", "model.width")
_MISSING = object()


class TrainingInterrupted(BaseException):
    """SIGINT or SIGTERM stopped training at a step boundary.

    Attributes:
        signum: the signal.
        step: the global step training stopped after.
        checkpoint: the checkpoint written for it (None when the epoch's own checkpoint,
            ``last.ckpt``, is the place to resume from).
    """

    def __init__(self, signum: int, step: int, checkpoint: Path | None) -> None:
        super().__init__(f"{signal.Signals(signum).name} at step {step}")
        self.signum = signum
        self.step = step
        self.checkpoint = checkpoint


class StopOnSignal(L.Callback):
    """Turn SIGINT and SIGTERM during training into a stop at the next step boundary.

    The step that is running finishes (its weights, optimizer state and logged metrics are
    complete), ``<dirpath>/<filename>.ckpt`` is written with the data loader's position in the
    epoch, and :class:`TrainingInterrupted` ends the fit. When the signal comes during the last
    step of an epoch, the epoch finishes instead (validation and ``last.ckpt``) and training
    stops before the next one. A second signal stops at once, without a checkpoint. Under DDP the
    ranks agree on the stop at each step, so a signal to one rank stops all at the same step.

    Args:
        dirpath: the checkpoint directory.
        filename: the checkpoint's name, without ``.ckpt``.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self, dirpath: str | Path, filename: str = "interrupted") -> None:
        self.path = Path(dirpath) / f"{filename}.ckpt"
        self.signum: int | None = None
        self.stopping = False
        self.checkpoint: Path | None = None
        self._previous: dict[int, Any] = {}

    def _handle(self, signum: int, frame: Any) -> None:
        if self.signum is not None:
            self._restore()
            raise KeyboardInterrupt
        self.signum = signum
        print(
            f"\n{signal.Signals(signum).name}: training stops after this step and saves a "
            "checkpoint (send it again to stop at once, without one)",
            file=sys.stderr,
            flush=True,
        )

    def _restore(self) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)
        self._previous = {}

    def on_train_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if threading.current_thread() is not threading.main_thread():
            return  # signal handlers can only be set from the main thread
        for signum in self.SIGNALS:
            self._previous[signum] = signal.getsignal(signum)
            signal.signal(signum, self._handle)

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        if self.stopping:
            return
        if not trainer.strategy.reduce_boolean_decision(self.signum is not None, all=False):
            return
        self.stopping = True
        if not trainer.fit_loop.epoch_loop.batch_progress.is_last_batch:
            trainer.save_checkpoint(self.path)
            self.checkpoint = self.path

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx) -> None:
        # The previous step has finished, its metrics are logged: stop here.
        if self.stopping:
            raise TrainingInterrupted(
                self.signum or signal.SIGTERM, trainer.global_step, self.checkpoint
            )

    def on_train_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._restore()

    def on_exception(
        self, trainer: L.Trainer, pl_module: L.LightningModule, exc: BaseException
    ) -> None:
        self._restore()


class RunStarted(L.Callback):
    """Call ``commit`` once, when the first training step of this process has finished."""

    def __init__(self, commit: Callable[[], None]) -> None:
        self.commit = commit
        self.done = False

    def __call__(self) -> None:
        if not self.done:
            self.done = True
            self.commit()

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        self()


def _moved(value: Any, old: str, new: str) -> Any:
    if isinstance(value, str) and (value == old or value.startswith(old + os.sep)):
        return new + value[len(old) :]
    if isinstance(value, dict):
        return {_moved(k, old, new): _moved(v, old, new) for k, v in value.items()}
    return value


class FollowMovedRun(L.Callback):
    """Checkpoint callbacks keep absolute paths in their saved state, and Lightning drops their
    best-score tracking (keeping the old best path) when the checkpoint directory differs: when
    a resumed run's directory has moved since the checkpoint, point those paths to the new
    place before they are loaded."""

    def on_load_checkpoint(self, trainer: L.Trainer, pl_module: L.LightningModule, checkpoint):
        states = checkpoint.get("callbacks", {})
        for cb in trainer.callbacks:
            if not isinstance(cb, ModelCheckpoint) or cb.state_key not in states:
                continue
            old = states[cb.state_key].get("dirpath")
            if old and cb.dirpath and old != cb.dirpath:
                states[cb.state_key] = _moved(states[cb.state_key], old, cb.dirpath)


class AtomicCheckpointIO(TorchCheckpointIO):
    """Checkpoints written to a temporary file beside the target, then renamed over it: a
    process killed while saving leaves the previous checkpoint whole."""

    def save_checkpoint(
        self, checkpoint: dict[str, Any], path: str | Path, storage_options: Any = None
    ) -> None:
        if "://" in str(path) or storage_options is not None:
            return super().save_checkpoint(checkpoint, path, storage_options)
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp")
        with open(tmp, "wb") as fh:
            torch.save(checkpoint, fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
        return None


class _AppendingWriter(ExperimentWriter):
    """Lightning's CSV writer deletes an existing ``metrics.csv`` when it starts; this one keeps
    it and, from its first save, drops the rows of steps >= ``purge_step``."""

    def __init__(self, log_dir: str, purge_step: int | None) -> None:
        self._purge_step = purge_step
        self._kept: list[dict[str, str]] | None = None
        super().__init__(log_dir)

    def _check_log_dir_exists(self) -> None:
        if not os.path.isfile(self.metrics_file_path):
            return
        with open(self.metrics_file_path, newline="") as fh:
            reader = csv.DictReader(fh)
            rows = list(reader)
            self.metrics_keys = sorted(reader.fieldnames or [])
        if self._purge_step is not None:
            kept = [r for r in rows if float(r.get("step") or 0) < self._purge_step]
            if len(kept) < len(rows):
                self._kept = kept  # rewritten at the first save: nothing changes before training

    def save(self) -> None:
        if self._kept is not None and self.metrics:
            with open(self.metrics_file_path, "w", newline="") as fh:
                writer = csv.DictWriter(fh, fieldnames=self.metrics_keys)
                writer.writeheader()
                writer.writerows(self._kept)
            self._kept = None
        super().save()


class ResumableCSVLogger(CSVLogger):
    """:class:`~lightning.pytorch.loggers.CSVLogger` that appends to the ``metrics.csv`` of a
    resumed run and drops its rows of steps >= ``purge_step`` (logged after the checkpoint)."""

    def __init__(self, *args: Any, purge_step: int | None = None, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._purge_step = purge_step

    @property
    @rank_zero_experiment
    def experiment(self) -> ExperimentWriter:
        if self._experiment is None:
            self._fs.makedirs(self.root_dir, exist_ok=True)
            self._experiment = _AppendingWriter(self.log_dir, self._purge_step)
        return self._experiment


# ----------------------------------------------------------------------------- run directories
def run_dir_of(resume: str | Path) -> Path:
    """The run directory of ``resume``: the directory itself, or for a checkpoint file
    ``<run>/checkpoints/<name>.ckpt``, ``<run>``."""
    path = Path(resume).expanduser().absolute()
    if path.suffix == ".ckpt":
        return path.parent.parent
    return path


def checkpoint_step(path: Path) -> int:
    """The global step a Lightning checkpoint was written at."""
    ckpt = read_checkpoint(path, mmap=True)
    return int(ckpt["global_step"])


def resume_checkpoint(resume: str | Path) -> Path:
    """The checkpoint to resume from: the file ``resume`` names, or in a run directory the newest
    (highest global step) of ``checkpoints/interrupted.ckpt`` and ``checkpoints/last*.ckpt``.

    Raises:
        ConfigError: no such file, or no checkpoint in the run.
    """
    path = Path(resume).expanduser().absolute()
    if path.suffix == ".ckpt":
        if not path.is_file():
            raise ConfigError(f"resume={resume}: no such checkpoint file")
        if path.parent.name != rundir.CHECKPOINTS:
            raise ConfigError(
                f"resume={resume}: a checkpoint to resume must be in a run's checkpoints/ folder"
            )
        return path
    ckpt_dir = path / rundir.CHECKPOINTS
    found = [p for p in ckpt_dir.glob("*.ckpt") if p.name.startswith(("last", "interrupted"))]
    if not found:
        raise ConfigError(
            f"resume={resume}: no checkpoint to resume ({ckpt_dir}/last.ckpt or interrupted.ckpt)"
        )
    return max(found, key=lambda p: (checkpoint_step(p), p.stat().st_mtime_ns))


def _leaves(cfg: DictConfig | dict, prefix: str = "") -> dict[str, Any]:
    container = OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else cfg
    out: dict[str, Any] = {}
    for key, value in container.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict) and value:
            out.update(_leaves(value, f"{name}."))
        else:
            out[name] = value
    return out


def _comparable(cfg: DictConfig) -> DictConfig:
    """``cfg`` with ``run_dir`` replaced by the fixed token ``<run_dir>`` and ``resume`` cleared,
    so that paths under the run compare equal wherever the run directory lies."""
    cfg = cfg.copy()
    OmegaConf.set_struct(cfg, False)
    cfg.run_dir = "<run_dir>"
    cfg.resume = None
    return cfg


def _changeable(key: str) -> bool:
    return any(key == k or key.startswith(f"{k}.") for k in CHANGEABLE_ON_RESUME)


def _override_keys(overrides: Sequence[str]) -> list[str]:
    """The config keys or groups the Hydra override strings ``overrides`` name."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    parsed = OverridesParser.create().parse_overrides(list(overrides))
    return [o.key_or_group for o in parsed if not o.key_or_group.startswith("hydra")]


def resume_config(
    requested: DictConfig, defaults: DictConfig, overrides: Sequence[str] = ()
) -> DictConfig:
    """The config of the run ``requested.resume`` names, read back from its ``config.yaml``.

    ``requested`` is the command line's config, ``defaults`` the config composed without
    overrides and ``overrides`` the command line's override strings. Every setting the command
    line sets (that differs from ``defaults``, or that an override names, such as
    ``model=double_prong`` with the default model) must equal the run's, except
    :data:`CHANGEABLE_ON_RESUME`, which replace them.

    Raises:
        ConfigError: no run there, or an override that contradicts the run's config, naming the
            field, both values and what may change.
    """
    resume = requested.resume
    run = run_dir_of(resume)
    saved_path = run / rundir.CONFIG
    if not saved_path.is_file():
        raise ConfigError(
            f"resume={resume}: {run} has no config.yaml (not a dpocc run, or one that never "
            "finished a training step)"
        )
    saved = OmegaConf.load(saved_path)
    if "resume" not in saved:
        raise ConfigError(
            f"resume={resume}: its config.yaml was written by a dpocc without resume=; start a "
            "new run"
        )
    ignored = ("run_dir", "resume")
    want, base, have = (_leaves(_comparable(c)) for c in (requested, defaults, saved))
    changes: dict[str, Any] = {}
    conflicts: list[str] = []
    named = _override_keys(overrides)
    # module.* takes most of its values from other sections (interpolations): a conflict is
    # named by the section's key first, the one the user typed
    for key in sorted(set(want) | set(base), key=lambda k: (k.startswith("module."), k)):
        if key in ignored:
            continue
        new, default = want.get(key, _MISSING), base.get(key, _MISSING)
        if new == default and not any(key == n or key.startswith(f"{n}.") for n in named):
            continue  # not set on the command line
        old = have.get(key, _MISSING)
        if new == old or (key in _DERIVED_WHEN_NULL and new is None):
            continue
        if _changeable(key):
            changes[key] = new
            continue
        show_new = "(removed)" if new is _MISSING else repr(new)
        show_old = "(absent)" if old is _MISSING else repr(old)
        conflicts.append(f"{key}={show_new} (the run has {show_old})")
    if conflicts:
        more = f", and {len(conflicts) - 1} more" if len(conflicts) > 1 else ""
        raise ConfigError(
            f"resume={resume}: the command line contradicts the run's config.yaml: "
            f"{conflicts[0]}{more}; a resume may change only {', '.join(CHANGEABLE_ON_RESUME)} "
            "(drop the override, or start a new run)"
        )
    OmegaConf.set_struct(saved, False)
    for key, value in changes.items():
        if value is _MISSING:
            parent, _, leaf = key.rpartition(".")
            node = OmegaConf.select(saved, parent) if parent else saved
            if node is not None:
                node.pop(leaf, None)
        else:
            OmegaConf.update(saved, key, value, force_add=True)
    saved.run_dir = str(run)
    saved.resume = str(Path(resume).expanduser().absolute())
    return saved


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
