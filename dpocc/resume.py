"""Interrupting and resuming a training run (used by :mod:`dpocc.train`); the directory itself,
its lock, its start guard and its checkpoints belong to :class:`dpocc.rundir.RunDirectory`.

- SIGINT (Ctrl-C) or SIGTERM stops training at the next step boundary and writes
  ``checkpoints/interrupted.ckpt`` (:class:`StopOnSignal`); every checkpoint file is replaced
  atomically and carries a checksum of its tensors (:class:`dpocc.checkpoints.AtomicCheckpointIO`),
  so a kill -9 leaves the previous one intact;
- ``config.yaml`` is written when the first step has finished (:class:`RunStarted`);
- ``resume=<run dir>`` takes every setting from the run's ``config.yaml`` and refuses an override
  that contradicts it (:func:`resume_config`); the loggers hide or drop what the stopped run
  logged after the checkpoint it resumes from, so no step appears twice.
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
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.loggers import CSVLogger
from lightning.pytorch.loggers.csv_logs import ExperimentWriter
from lightning.pytorch.loggers.logger import rank_zero_experiment
from omegaconf import DictConfig, OmegaConf

from dpocc import rundir
from dpocc.errors import ConfigError
from dpocc.rundir import run_dir_of

__all__ = [
    "CHANGEABLE_ON_RESUME",
    "FollowMovedRun",
    "ResumableCSVLogger",
    "RunStarted",
    "StopOnSignal",
    "TrainingInterrupted",
    "resume_config",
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
                states[cb.state_key] = rundir.relocate(states[cb.state_key], old, cb.dirpath)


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
