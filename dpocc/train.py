"""Train any network in either stage: ``python -m dpocc.train`` (or ``dpocc-train``).

Examples::

    python -m dpocc.train model=prednet stage=one_step data.root=data/sim
    python -m dpocc.train stage=recursive init_from=runs/.../checkpoints/last.ckpt
    python -m dpocc.train -m model=double_prong,prednet loss.alpha=1,10,100
    python -m dpocc.train resume=runs/prednet/one_step/2026-12-16_10-00-00   # after Ctrl-C, kill

Each run writes into its run directory: ``config.yaml`` (the resolved config, which evaluation
and ``resume=`` read back; written when the first training step has finished),
``checkpoints/`` (``best-epoch*.ckpt`` by ``val/mse``, ``last.ckpt`` at the end of every epoch,
``interrupted.ckpt`` after SIGINT or SIGTERM), TensorBoard events under ``tb/`` and
``metrics.json`` at the end. A start that fails before its first training step leaves the
directory as it was; see :mod:`dpocc.resume`.

A config or data error (including a dataset split without windows) stops the run before any work
and prints one line on stderr (exit status 1; ``HYDRA_FULL_ERROR=1`` shows the traceback). A
step that leaves non-finite weights stops the run, and no checkpoint of such weights is written
(:mod:`dpocc.guards`).
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import signal
import sys
import time
from pathlib import Path
from typing import Any

import hydra
import lightning as L
import torch
from hydra.core.global_hydra import GlobalHydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from lightning.pytorch.callbacks import EarlyStopping, ModelCheckpoint, Timer
from lightning.pytorch.loggers import TensorBoardLogger
from lightning.pytorch.utilities import rank_zero_only
from omegaconf import DictConfig, OmegaConf, open_dict

from dpocc import rundir
from dpocc.checkpoints import AtomicCheckpointIO, read_checkpoint
from dpocc.cluster import ddp_refusal, launcher_config
from dpocc.commands import hydra_quoted, override_word, resume_command
from dpocc.conf import CONF_MODULE, CONF_PATH
from dpocc.data import OccupancyDataModule
from dpocc.errors import ConfigError, one_line_errors
from dpocc.forecaster import OccupancyForecaster
from dpocc.guards import FiniteWeightsGuard
from dpocc.identity import dataset_identity
from dpocc.labels import override_values
from dpocc.metrics import METRIC_NAMES
from dpocc.precision import resolve_precision
from dpocc.quiet import quiet_lightning
from dpocc.resume import (
    FollowMovedRun,
    ResumableCSVLogger,
    RunStarted,
    StopOnSignal,
    TrainingInterrupted,
    resume_config,
)
from dpocc.rundir import RunDirectory, RunLocked, StartGuard, checkpoint_step, run_dir_of
from dpocc.shards import ShardError, check_sizes, empty_splits, load_manifest
from dpocc.threads import ThreadTunerCallback, configure_threads

__all__ = [
    "ConfigError",
    "TrainingInterrupted",
    "build",
    "load_init_weights",
    "main",
    "objective_value",
    "train",
    "train_stages",
    "validate_config",
    "validate_sweep",
]

_IMPORTED_NS = time.time_ns()  # before Hydra creates the run directory (see StartGuard)


def _hydra_run_dir(resume: str | None, default: str) -> str:
    """``hydra.run.dir``: the run being resumed, else ``default``."""
    return str(run_dir_of(resume)) if resume else default


# Overrides that never name a multirun job's directory: paths, and what every job shares.
_UNNAMED = ("init_from", "ckpt_path", "resume", "data.root", "run_dir", "hydra.run.dir")
_UNNAMED += ("experiment", "objective", "stages")
_SWEEP_FUNCTION = re.compile(r"^\s*(range|choice|glob|interval|tag)\(")
_BRACKETED = re.compile(r"\[[^\[\]]*\]|\{[^{}]*\}|'[^']*'|\"[^\"]*\"")
_JOB_NAME_MAX = 100  # characters: far below a file name's 255, readable in TensorBoard


def _swept(value: str) -> bool:
    """Whether a command-line override value gives several values (``a,b`` or a sweep function;
    the commas inside lists, dicts and quotes do not count)."""
    if _SWEEP_FUNCTION.match(value):
        return True
    flat = value
    while True:
        shorter = _BRACKETED.sub("", flat)
        if shorter == flat:
            return "," in flat
        flat = shorter


def _job_name(num: Any, overrides: Any) -> str:
    """A multirun job's directory name: its number, then the overrides the sweep varies (those
    given with several values on the command line; all of the job's when none is known, e.g.
    under Optuna), without paths and the keys of ``_UNNAMED``. A name longer than
    ``_JOB_NAME_MAX`` is cut and ends in a hash of the whole, so names stay unique and short."""
    swept = set()
    for arg in sys.argv[1:]:
        key, eq, value = arg.lstrip("~+").partition("=")
        if eq and _swept(value):
            swept.add(key)
    kept = []
    for item in overrides or []:
        key, _, value = str(item).lstrip("~+").partition("=")
        if key in _UNNAMED or "/" in value:
            continue
        if swept and key not in swept:
            continue
        kept.append(str(item))
    name = ",".join(kept)
    if len(name) > _JOB_NAME_MAX:
        digest = hashlib.sha1(name.encode()).hexdigest()[:8]
        name = f"{name[: _JOB_NAME_MAX - 9]}-{digest}"
    return f"{num}_{name}" if name else str(num)


if not OmegaConf.has_resolver("dpocc.run_dir"):
    OmegaConf.register_new_resolver("dpocc.run_dir", _hydra_run_dir)
    OmegaConf.register_new_resolver("dpocc.job_name", _job_name)


def _is_multirun() -> bool:
    return HydraConfig.initialized() and HydraConfig.get().mode == RunMode.MULTIRUN


def _uses_ddp(trainer_cfg: DictConfig) -> bool:
    strategy = str(trainer_cfg.get("strategy", "auto") or "auto").lower()
    if "ddp" in strategy:
        return True
    devices = trainer_cfg.get("devices", 1)
    if isinstance(devices, int) and devices > 1:
        return True
    if isinstance(devices, list | tuple) or str(devices) in ("-1", "auto"):
        accel = str(trainer_cfg.get("accelerator", "cpu"))
        return accel != "cpu" and torch.cuda.device_count() > 1
    return False


def validate_config(cfg: DictConfig) -> dict[str, Any]:
    """Fail before any work on a bad config; return the dataset manifest.

    Raises:
        ConfigError: naming the field, its value and what is allowed.
        ShardError: when ``data.root`` holds no valid dataset.
    """
    alpha = cfg.loss.alpha
    if not isinstance(alpha, int | float) or alpha < 0 or not math.isfinite(alpha):
        raise ConfigError(f"loss.alpha must be a finite number >= 0, got {alpha!r}")
    cells = cfg.loss.get("dynamic_cells")
    if cells is not None and (isinstance(cells, bool) or not isinstance(cells, int) or cells < 1):
        raise ConfigError(
            f"loss.dynamic_cells must be null or an integer >= 1 (16384: the paper's 128 x 128), "
            f"got {cells!r}"
        )
    seq = cfg.stage.sequence_length
    if not isinstance(seq, int) or seq < 2:
        raise ConfigError(f"stage.sequence_length must be an integer >= 2, got {seq!r}")
    es = cfg.stage.extrap_start
    if es is not None and (not isinstance(es, int) or not 1 <= es < seq):
        raise ConfigError(
            f"stage.extrap_start must be null (teacher forcing) or an integer in [1, "
            f"sequence_length - 1] = [1, {seq - 1}], got {es!r}"
        )
    threads = cfg.get("threads", "auto")
    if threads != "auto" and (
        isinstance(threads, bool) or not isinstance(threads, int) or threads < 1
    ):
        raise ConfigError(f"threads must be 'auto' or an integer >= 1, got {threads!r}")
    if cfg.stage.lr is None or float(cfg.stage.lr) <= 0:
        raise ConfigError(f"stage.lr must be > 0, got {cfg.stage.lr!r}")
    if _is_multirun() and _uses_ddp(cfg.trainer):
        # allowed only where SLURM starts one process per device (dpocc/cluster.py)
        refusal = ddp_refusal(cfg.trainer, launcher_config())
        if refusal:
            raise ConfigError(refusal)
    _objective_metric(cfg.get("objective", DEFAULT_OBJECTIVE))
    root = Path(str(cfg.data.root))
    if not root.is_dir():
        raise ShardError(
            f"data.root={root}: no such directory (generate it: python -m dpocc.generate)"
        )
    manifest = load_manifest(root)
    seq_data = manifest.get("sequence_length")
    if seq_data is not None and int(seq_data) != seq:
        raise ConfigError(
            f"stage.sequence_length={seq} but the dataset at {root} has windows of "
            f"{seq_data} frames"
        )
    shape = int(manifest["grid"]["height"]), int(manifest["grid"]["width"])  # load_manifest checked
    _fit_model_to_grid(cfg, shape, root)
    model_cfg = OmegaConf.to_container(cfg.model, resolve=True)
    down = _model_downsampling(model_cfg)
    if down > 1 and (shape[0] % down or shape[1] % down):
        raise ConfigError(
            f"grid {shape[0]}x{shape[1]} of {root} is not divisible by the downsampling factor "
            f"{down} of model={model_cfg.get('_target_')}; use a grid whose size is a multiple "
            f"of {down} or a model with fewer layers"
        )
    needed = ("train", "val", "test") if cfg.get("test_after_fit", True) else ("train", "val")
    for split, reason in empty_splits(manifest).items():
        if split in needed:
            raise ShardError(f"data.root={root}: the {split} split has no windows: {reason}")
    check_sizes(root, manifest)
    return manifest


def _fit_model_to_grid(cfg: DictConfig, shape: tuple[int, int], root: Path) -> None:
    """Networks whose weights depend on the grid (MIM's per-cell peepholes) take ``height`` and
    ``width``: null means the dataset's grid; a value must match it."""
    for key, size in zip(("height", "width"), shape, strict=True):
        if key not in cfg.model:
            continue
        value = cfg.model[key]
        if value is None:
            with open_dict(cfg):
                cfg.model[key] = size
        elif int(value) != size:
            raise ConfigError(
                f"model.{key}={value} but the dataset at {root} has a {shape[0]}x{shape[1]} "
                f"grid; set model.{key}=null to follow the data"
            )


def _model_downsampling(model_cfg: dict[str, Any]) -> int:
    net = hydra.utils.instantiate(model_cfg)
    return int(getattr(net, "downsampling", 1))


def load_init_weights(module: OccupancyForecaster, path: str | Path) -> None:
    """Load only the network weights of a checkpoint (``init_from``), e.g. stage 1 -> stage 2.

    Raises:
        ConfigError: in one line, naming the checkpoint's network and this run's when the weights
            do not fit (not the list of every key).
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"init_from={path}: no such checkpoint file")
    ckpt = read_checkpoint(path)
    state = {
        k[len("net.") :]: v for k, v in ckpt.get("state_dict", {}).items() if k.startswith("net.")
    }
    if not state:
        raise ConfigError(f"init_from={path}: the checkpoint holds no network weights ('net.*')")
    net_cfg = (ckpt.get("hyper_parameters") or {}).get("net")
    target = net_cfg.get("_target_") if isinstance(net_cfg, dict) else None
    theirs = str(target).rsplit(".", 1)[-1] if target else "network"
    ours = type(module.net).__name__
    if theirs not in ("network", ours):
        raise ConfigError(
            f"init_from={path}: the checkpoint holds a {theirs}, this run builds a {ours}; "
            f"pass model= of the checkpoint's network, or a checkpoint of a {ours}"
        )
    own = module.net.state_dict()
    missing = [k for k in own if k not in state]
    unexpected = [k for k in state if k not in own]
    reshaped = [k for k in own if k in state and state[k].shape != own[k].shape]
    if missing or unexpected or reshaped:
        first = (
            f"{reshaped[0]} is {list(state[reshaped[0]].shape)} there, "
            f"{list(own[reshaped[0]].shape)} here"
            if reshaped
            else f"{(missing or unexpected)[0]} is {'missing' if missing else 'unexpected'}"
        )
        raise ConfigError(
            f"init_from={path}: the checkpoint's {theirs} weights do not fit this run's {ours} "
            f"({len(missing)} missing, {len(unexpected)} unexpected, {len(reshaped)} of another "
            f"shape; {first}): was it trained with other model.* sizes?"
        )
    module.net.load_state_dict(state, strict=True)


def _instantiate_dict(
    group: DictConfig | None,
    extra: dict[type, dict[str, Any]] | None = None,
    name: str = "callbacks",
) -> list[Any]:
    """Instantiate every entry of a callbacks or logger group (``name``, for messages); an entry
    set to null or false is off. ``extra`` maps a target class to keyword arguments it gets.

    Raises:
        ConfigError: an entry that is neither off nor a config with ``_target_``.
    """
    if not group:
        return []
    out = []
    for key, v in group.items():
        if v is None or v is False:
            continue
        if not isinstance(v, DictConfig) or "_target_" not in v:
            raise ConfigError(
                f"{name}.{key}={v!r}: expected a config with _target_, or null / false to turn "
                "it off"
            )
        cls = hydra.utils.get_class(v._target_)
        kwargs = next((kw for c, kw in (extra or {}).items() if issubclass(cls, c)), {})
        out.append(hydra.utils.instantiate(v, **kwargs))
    return out


def build(
    cfg: DictConfig,
    *,
    resume_from: str | Path | None = None,
    callbacks: list[L.Callback] | None = None,
    overrides: list[str] | None = None,
) -> tuple[OccupancyDataModule, OccupancyForecaster, L.Trainer]:
    """Validate ``cfg`` (:func:`validate_config`), then build the DataModule, the LightningModule
    and the Trainer.

    Args:
        cfg: the training config.
        resume_from: the checkpoint a resumed fit starts from: ``init_from`` is then not loaded,
            and the loggers hide (TensorBoard) or drop (CSV) what was logged after it.
        callbacks: more callbacks for the Trainer.
        overrides: the overrides the run was started with: what they set (and the stage) is
            logged with the hyperparameters, so that TensorBoard's HPARAMS tab shows what a
            sweep varied.
    """
    validate_config(cfg)
    datamodule: OccupancyDataModule = hydra.utils.instantiate(cfg.data)
    if "module" not in cfg:
        raise ConfigError(
            "the config has no module (the LightningModule's config group): a run made by an "
            "older dpocc; resume it with that version, or start it again"
        )
    module: OccupancyForecaster = hydra.utils.instantiate(cfg.module, _recursive_=False)
    module.run_hparams = {"stage": str(cfg.stage.name)}
    module.run_hparams.update(
        {
            k: _hparam_value(v)
            for k, v in override_values(overrides or []).items()
            if k not in _LOGGED_BY_THE_MODULE
        }
    )
    if cfg.get("init_from") and resume_from is None:
        load_init_weights(module, cfg.init_from)
    all_callbacks = [
        *_instantiate_dict(cfg.get("callbacks")),
        FiniteWeightsGuard(),
        *(callbacks or []),
    ]
    threads = cfg.get("threads", "auto")
    if threads == "auto":
        all_callbacks.append(ThreadTunerCallback())
    else:
        configure_threads(threads)
    logger_kwargs: dict[type, dict[str, Any]] = {}
    if resume_from is not None:
        step = checkpoint_step(Path(resume_from))
        # TensorBoard hides the events of steps >= purge_step written before it (by the run
        # that stopped after the checkpoint); the CSV logger drops those rows.
        all_callbacks.append(FollowMovedRun())
        logger_kwargs = {
            TensorBoardLogger: {"purge_step": step},
            ResumableCSVLogger: {"purge_step": step},
        }
    trainer = hydra.utils.instantiate(
        cfg.trainer,
        precision=resolve_precision(cfg.trainer.precision, str(cfg.trainer.accelerator)),
        callbacks=all_callbacks,
        logger=_instantiate_dict(cfg.get("logger"), logger_kwargs, "logger") or False,
        default_root_dir=str(cfg.run_dir),
        plugins=[AtomicCheckpointIO()],
        enable_autolog_hparams=False,  # the module logs them, with the hp/ metrics
    )
    return datamodule, module, trainer


# Overrides whose values the module logs among its hyperparameters under a short name
# (forecaster.on_fit_start): not logged twice (HPARAMS showed both alpha and loss.alpha).
_LOGGED_BY_THE_MODULE = frozenset(
    {"loss.alpha", "stage.lr", "stage.extrap_start", "stage.sequence_length"}
)


def _hparam_value(value: str) -> str | float:
    """An override's value for TensorBoard's HPARAMS: a number where it is one (sortable)."""
    try:
        return float(value)
    except ValueError:
        return value


def _defaults() -> DictConfig:
    """The training config composed without overrides (what ``resume`` compares against)."""
    if GlobalHydra.instance().is_initialized():
        return hydra.compose("train", overrides=[])
    with hydra.initialize_config_module(CONF_MODULE, version_base="1.3"):
        return hydra.compose("train", overrides=[])


@rank_zero_only
def _write_config(run: RunDirectory, cfg: DictConfig, overrides: list[str] | None) -> None:
    run.write_config(cfg, overrides)


def _finite(value: Any) -> Any:
    """``value`` with NaN and infinities as None (JSON has no token for them)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


def _checkpoints(trainer: L.Trainer, run_dir: Path) -> tuple[str | None, str | None]:
    """The best and the last checkpoint the fit wrote, relative to the run directory."""
    best = last = None
    for cb in trainer.callbacks:
        if not isinstance(cb, ModelCheckpoint) or not cb.best_model_path:
            continue
        path = Path(cb.best_model_path)
        rel = str(path.relative_to(run_dir)) if path.is_relative_to(run_dir) else str(path)
        if cb.monitor is None:
            last = last or rel
        else:
            best = best or rel
    return best, last


def _stopped_by(trainer: L.Trainer) -> str:
    """Why the fit ended: ``early_stopping`` (its patience ran out), ``max_epochs``,
    ``max_steps``, ``max_time`` or ``other`` (a callback, a signal)."""
    for cb in trainer.callbacks:
        if isinstance(cb, EarlyStopping) and cb.stopped_epoch > 0:
            return "early_stopping"
    if trainer.max_epochs not in (None, -1) and trainer.current_epoch >= trainer.max_epochs:
        return "max_epochs"
    if trainer.max_steps not in (None, -1) and trainer.global_step >= trainer.max_steps:
        return "max_steps"
    timer = next((cb for cb in trainer.callbacks if isinstance(cb, Timer)), None)
    if timer is not None and timer.time_remaining() is not None and timer.time_remaining() <= 0:
        return "max_time"
    return "other"


def _hydra_dir_besides(run_dir: Path) -> StartGuard | None:
    """A guard of Hydra's output directory when it is neither ``run_dir`` nor around it or in it
    (``run_dir=`` given on the command line): it stays empty and is removed at the end."""
    if not HydraConfig.initialized():
        return None
    out = Path(HydraConfig.get().runtime.output_dir).absolute()
    if out == run_dir or out in run_dir.parents or run_dir in out.parents:
        return None
    return StartGuard(out, _IMPORTED_NS)


def train(
    cfg: DictConfig,
    *,
    defaults: DictConfig | None = None,
    overrides: list[str] | None = None,
    in_job: bool = False,
) -> dict[str, Any]:
    """Validate, train, test and write ``metrics.json``; return its content.

    With ``cfg.resume`` set, the run's own ``config.yaml`` is the config and training continues
    from its newest checkpoint (see :func:`dpocc.resume.resume_config`: ``defaults`` is the
    config without overrides, composed here when not given; ``overrides`` the override strings
    ``cfg`` was composed with, under Hydra its command line's). ``in_job``: one stage of a
    :func:`train_stages` job, which may resume inside a multirun.

    Raises:
        ConfigError: a bad config, before anything is written.
        TrainingInterrupted: SIGINT or SIGTERM stopped training; resume with ``resume=<run>``.
    """
    resuming = bool(cfg.get("resume"))
    quiet_lightning(resuming)
    run = RunDirectory(run_dir_of(cfg.resume) if resuming else str(cfg.run_dir))
    guard = StartGuard(run.path, _IMPORTED_NS if HydraConfig.initialized() else None)
    try:
        run.lock()  # before anything looks at the directory: one writer
    except RunLocked:
        guard.discard()
        raise
    try:
        return _train(cfg, run, guard, defaults, overrides, in_job)
    finally:
        run.unlock()


def _train(
    cfg: DictConfig,
    run: RunDirectory,
    guard: StartGuard,
    defaults: DictConfig | None,
    overrides: list[str] | None,
    in_job: bool,
) -> dict[str, Any]:
    """:func:`train` in a run directory whose lock this process holds."""
    resuming = bool(cfg.get("resume"))
    run_dir = run.path
    stray = _hydra_dir_besides(run_dir)  # Hydra's output directory when run_dir= points elsewhere
    typed = None  # the overrides a fresh run records (a resume keeps the first run's)
    if not resuming:
        typed = list(overrides) if overrides is not None else []
        if overrides is None and HydraConfig.initialized():
            typed = list(HydraConfig.get().overrides.task)
    started = RunStarted(lambda: _write_config(run, cfg, typed))
    try:
        if cfg.get("ckpt_path") is not None:
            raise ConfigError(
                f"ckpt_path={cfg.ckpt_path}: resuming takes resume=<run dir> (or "
                "resume=<run dir>/checkpoints/<file>.ckpt), which reads the run's config.yaml back"
            )
        resume_from = None
        if resuming:
            if _is_multirun() and not in_job:
                raise ConfigError(
                    f"resume={cfg.resume}: resume one run at a time, not in a multirun"
                )
            if stray is not None:
                raise ConfigError(
                    f"resume={cfg.resume}: hydra.run.dir={stray.run_dir} is not that run's "
                    "directory (resume= sets it; drop hydra.run.dir)"
                )
            if overrides is None and HydraConfig.initialized():
                overrides = list(HydraConfig.get().overrides.task)
            defaults = defaults if defaults is not None else _defaults()
            cfg = resume_config(cfg, defaults, overrides or [])
            resume_from = run.resume_checkpoint(cfg.resume)
            run.refuse_finished(cfg.trainer.max_epochs, cfg.resume)
        else:
            with open_dict(cfg):
                cfg.run_dir = str(run_dir)
            run.prepare_fresh_start()
        L.seed_everything(int(cfg.seed), workers=True, verbose=False)  # stderr: errors alone
        datamodule, module, trainer = build(
            cfg, resume_from=resume_from, callbacks=[started], overrides=typed
        )
        trainer.fit(module, datamodule=datamodule, ckpt_path=resume_from, weights_only=True)
        stop = next((cb for cb in trainer.callbacks if isinstance(cb, StopOnSignal)), None)
        if stop is not None and (stop.stopping or stop.signum is not None):
            # the signal came in the last step or after it: the fit is complete, skip the test
            raise TrainingInterrupted(stop.signum or signal.SIGTERM, trainer.global_step, None)
        started()  # a resumed fit with no step left to train still completes the run
    except BaseException:
        if not started.done:
            guard.discard()
        raise
    finally:
        if stray is not None:
            stray.discard()
    best, last = _checkpoints(trainer, run_dir)
    windows = meter = None
    if cfg.get("test_after_fit", True):
        if trainer.world_size == 1:  # one process sees every window: keep each one's values
            from dpocc.evaluate import WindowIds
            from dpocc.metrics import metric_set

            module.test_metrics = metric_set(module.horizon, record_windows=True)
            windows = WindowIds()
            trainer.callbacks.append(windows)
            from dpocc.cost import CostMeter

            meter = CostMeter()  # the tested network's cost (one process: every window timed)
            trainer.callbacks.append(meter)
        trainer.test(
            module,
            datamodule=datamodule,
            ckpt_path=str(run_dir / best) if best else None,
            weights_only=True,
            verbose=False,
        )
    summary = {
        "model": type(module.net).__name__,
        "model_config": OmegaConf.to_container(cfg.model, resolve=True),
        "parameters": sum(p.numel() for p in module.net.parameters()),
        "stage": cfg.stage.name,
        "extrap_start": cfg.stage.extrap_start,
        "alpha": cfg.loss.alpha,
        "epochs": int(trainer.current_epoch),
        "global_step": int(trainer.global_step),
        "stopped_by": _stopped_by(trainer),
        "best_checkpoint": best,
        "last_checkpoint": last,
        "dataset": dataset_identity(cfg.data.root),
        **module.results,
    }
    if meter is not None and meter.record(module) is not None:
        summary["cost"] = meter.record(module)
    summary = _finite(summary)
    if trainer.is_global_zero:
        if windows is not None:  # before metrics.json, which marks the run finished
            from dpocc.evaluate import write_windows
            from dpocc.paired import windows_path

            meta = {"model": summary["model"], "split": "test", "checkpoint": best}
            meta.update(extrap_start=summary["extrap_start"], dataset=summary["dataset"])
            write_windows(
                windows_path(run_dir), windows.segments, windows.starts, module.test_metrics, meta
            )
        run.write_summary(summary)
        (run_dir / rundir.CHECKPOINTS / rundir.INTERRUPTED).unlink(missing_ok=True)  # superseded
        print(finished_line(run_dir, summary), flush=True)
    return summary


def finished_line(run_dir: Path, summary: dict[str, Any]) -> str:
    """The line a finished run prints: where it is, how long it trained and why it stopped,
    its validation MSE (at the last validation) and its test MSE, dynamic MSE and IS."""

    def mean(split: str, metric: str) -> str:
        value = (summary.get(split) or {}).get(metric, {}).get("mean")
        return "-" if value is None else f"{value:.4g}"

    test = (
        f"; test mse {mean('test', 'mse')}, dynamic mse {mean('test', 'dynamic_mse')}, "
        f"is {mean('test', 'is')}"
        if summary.get("test")
        else ""
    )
    return (
        f"finished {run_dir}: {summary['model']} {summary['stage']}, {summary['epochs']} epochs, "
        f"{summary['global_step']} steps (stopped by {summary.get('stopped_by', '?')}); "
        f"val mse {mean('val', 'mse')}{test}; all in {run_dir / rundir.METRICS}"
    )


# Overrides that train_stages sets for each stage itself: a job's own values are dropped.
_STAGE_KEYS = ("stage", "stages", "init_from", "run_dir", "resume", "hydra.run.dir")


def _override_key(override: str) -> str:
    return override.lstrip("~+").split("=", 1)[0].split("@", 1)[0]


def _resume_in_job(run: Path) -> dict[str, Any]:
    """Resume ``run`` inside a Hydra job (a multirun's, or one stage of :func:`train_stages`)."""
    from hydra import compose

    resumed = [f"resume={hydra_quoted(str(run))}"]
    return train(compose("train", resumed), overrides=resumed, in_job=True)


def _continue_job(cfg: DictConfig) -> dict[str, Any]:
    """One job of a multirun, run again into its directory (the same command and
    ``hydra.sweep.dir``): a finished job is kept (its ``metrics.json`` read back), an interrupted
    one resumes from its checkpoint, one not begun (or dead before its first checkpoint)
    starts."""
    run = RunDirectory(str(cfg.run_dir))
    if run.finished():
        print(f"{run.path}: finished already (metrics.json): kept", flush=True)
        return json.loads((run.path / rundir.METRICS).read_text())
    if (run.path / rundir.CONFIG).is_file() and run.checkpoint_files():
        print(f"{run.path}: resuming the interrupted job", flush=True)
        return _resume_in_job(run.path)
    return train(cfg)


def train_stages(cfg: DictConfig, overrides: list[str] | None = None) -> dict[str, Any]:
    """Train the stages ``cfg.stages`` names one after the other in one job, each in
    ``<run_dir>/<stage name>/``, each stage after the first starting from the previous stage's
    best checkpoint (``init_from``); return the last stage's summary.

    Every stage's config is composed from the job's overrides with ``stage=<name>``, so a
    ``-m`` sweep trains both stages of every job (``stages=[one_step,recursive]``). Run again
    into the same directory (the same ``hydra.run.dir`` or ``hydra.sweep.dir``), a job keeps
    the stages it finished (``metrics.json``) and resumes the one it stopped in.

    Args:
        cfg: the job's config (Hydra's), with ``stages`` a list of ``conf/stage`` names.
        overrides: the job's overrides (default: Hydra's task overrides).
    """
    from hydra import compose

    stages = [str(s) for s in cfg.stages]
    if cfg.get("resume"):
        raise ConfigError(
            f"resume={cfg.resume} with stages={stages}: run the same command again into the "
            "same directory (hydra.run.dir or hydra.sweep.dir), which resumes the stopped stage"
        )
    if overrides is None:
        overrides = list(HydraConfig.get().overrides.task) if HydraConfig.initialized() else []
    base = [o for o in overrides if _override_key(o) not in _STAGE_KEYS]
    job_dir = Path(str(cfg.run_dir)).absolute()
    summary: dict[str, Any] = {}
    init_from = cfg.get("init_from")
    for name in stages:
        run = job_dir / name
        stage_overrides = [
            *base,
            f"stage={name}",
            f"run_dir={hydra_quoted(str(run))}",
            "stages=null",
        ]
        if init_from:
            stage_overrides.append(f"init_from={hydra_quoted(str(init_from))}")
        if (run / rundir.METRICS).is_file():
            print(f"{run}: stage {name} finished already (metrics.json)", flush=True)
            summary = json.loads((run / rundir.METRICS).read_text())
        elif (run / rundir.CONFIG).is_file() and RunDirectory(run).checkpoint_files():
            print(f"{run}: resuming stage {name}", flush=True)
            summary = _resume_in_job(run)
        else:
            summary = train(compose("train", stage_overrides), overrides=stage_overrides)
        if not summary.get("best_checkpoint"):
            raise ConfigError(f"{run}: stage {name} saved no best checkpoint to continue from")
        init_from = str(run / summary["best_checkpoint"])
    return summary


DEFAULT_OBJECTIVE = "val/mse"


def _objective_metric(objective: Any) -> str:
    """The metric name of ``objective`` (``val/<metric>``, what sweepers optimise)."""
    split, _, name = str(objective).partition("/")
    if split != "val" or name not in METRIC_NAMES:
        allowed = ", ".join(f"val/{m}" for m in METRIC_NAMES)
        raise ConfigError(f"objective must be one of {allowed}, got {objective!r}")
    return name


def objective_value(summary: dict[str, Any], objective: str = DEFAULT_OBJECTIVE) -> float | None:
    """The mean of the validation metric ``objective`` names in a run's summary (its last
    validation epoch), or None when the run never validated."""
    return summary.get("val", {}).get(_objective_metric(objective), {}).get("mean")


def validate_sweep() -> None:
    """In job 0 of a multirun of Hydra's basic sweeper and launcher (one job after the other),
    before it starts: compose the config of every job of the sweep and :func:`validate_config`
    it (each stage's of a job with ``stages``), so that a bad value of a later job stops the
    sweep before any job trains.

    The jobs are those the sweeper made: its ``params`` and the command line's overrides as
    ``<hydra.sweep.dir>/multirun.yaml`` records them, split into jobs by
    :meth:`BasicSweeper.split_arguments`. Nothing is loaded beyond what :func:`validate_config`
    reads (each dataset's manifest, each network built once to read its downsampling). Outside
    job 0, under another sweeper or launcher (the SLURM launcher starts the jobs side by side,
    each checking its own config), or without that file, nothing is checked.

    Raises:
        ConfigError, ShardError: ``job <n> (<its swept overrides>)[, stage <name>]: <the
            error>; no job was started``.
    """
    from hydra import compose
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser

    hc = HydraConfig.get()
    basic = str(hc.sweeper.get("_target_", "")).endswith(".BasicSweeper") and str(
        hc.launcher.get("_target_", "")
    ).endswith(".BasicLauncher")
    if hc.job.num != 0 or not basic:
        return
    saved = Path(str(hc.sweep.dir)) / "multirun.yaml"
    if not saved.is_file():
        return
    sweep = OmegaConf.load(saved).hydra
    params = sweep.sweeper.get("params") or {}
    args = [*(f"{k}={v}" for k, v in params.items()), *sweep.overrides.task]
    parser = OverridesParser.create(config_loader=GlobalHydra.instance().config_loader())
    parsed = parser.parse_overrides(args)
    jobs = [job for batch in BasicSweeper.split_arguments(parsed, None) for job in batch]
    swept = {_override_key(o.get_key_element()) for o in parsed if o.is_sweep_override()}
    for num, overrides in enumerate(jobs):
        shown = [o for o in overrides if _override_key(o) in swept] or list(overrides)
        cfg = compose("train", overrides=list(overrides))
        stages = [str(s) for s in cfg.stages] if cfg.get("stages") else []
        base = [o for o in overrides if _override_key(o) not in _STAGE_KEYS]
        configs = [
            (f", stage {s}", compose("train", [*base, f"stage={s}", "stages=null"])) for s in stages
        ]
        for stage, job_cfg in configs or [("", cfg)]:
            try:
                validate_config(job_cfg)
            except (ConfigError, ShardError) as err:
                raise type(err)(
                    f"job {num} ({','.join(shown)}){stage}: {err}; no job was started"
                ) from None


@hydra.main(version_base="1.3", config_path=CONF_PATH, config_name="train")
def main(cfg: DictConfig) -> float | None:
    """Hydra entry point; returns the validation metric that ``objective`` names (for
    sweepers: ``hydra/sweeper=optuna`` minimises it). Job 0 of a multirun first checks the
    config of every job (:func:`validate_sweep`)."""
    job = None
    if _is_multirun():
        with one_line_errors("dpocc.train"):
            validate_sweep()
        job = f"job {HydraConfig.get().job.num} ({HydraConfig.get().job.override_dirname})"
    with one_line_errors("dpocc.train", job):
        try:
            if cfg.get("stages"):
                summary = train_stages(cfg)
            elif _is_multirun() and not cfg.get("resume"):
                summary = _continue_job(cfg)
            else:
                summary = train(cfg)
        except TrainingInterrupted as stop:
            saved = f"{stop.checkpoint} written; " if stop.checkpoint else ""
            if _is_multirun():
                sweep = override_word("hydra.sweep.dir", str(HydraConfig.get().sweep.dir))
                hint = (
                    "continue the sweep with the same command and "
                    f"{sweep} (finished jobs are kept, this one resumes)"
                )
            elif cfg.get("stages"):
                hint = "continue with the same command (finished stages are kept)"
            else:
                hint = (
                    f"resume with: {resume_command(run_dir_of(cfg.get('resume') or cfg.run_dir))}"
                )
            print(
                f"{signal.Signals(stop.signum).name}: training stopped after step {stop.step}; "
                f"{saved}{hint}",
                file=sys.stderr,
            )
            sys.exit(128 + stop.signum)
        return objective_value(summary, cfg.get("objective", DEFAULT_OBJECTIVE))


if __name__ == "__main__":
    from dpocc.overrides import refuse_unknown_overrides

    refuse_unknown_overrides("train", "dpocc.train")
    main()
