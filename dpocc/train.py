"""Train any network in either stage: ``python -m dpocc.train`` (or ``dpocc-train``).

Examples::

    python -m dpocc.train model=prednet stage=one_step data.root=data/sim
    python -m dpocc.train stage=recursive init_from=runs/.../checkpoints/last.ckpt
    python -m dpocc.train -m model=double_prong,prednet loss.alpha=1,10,100

Each run writes into its run directory: ``config.yaml`` (the resolved config, which evaluation
reads back), ``checkpoints/`` (best by ``val/mse`` and ``last.ckpt``), TensorBoard events under
``tb/`` and ``metrics.json`` at the end.

A config or data error (including a dataset split without windows) stops the run before any work
and prints one line on stderr (exit status 1; ``HYDRA_FULL_ERROR=1`` shows the traceback). A
step that leaves non-finite weights stops the run, and no checkpoint of such weights is written
(:mod:`dpocc.guards`).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import hydra
import lightning as L
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf, open_dict

from dpocc.cli import CONF_PATH
from dpocc.cluster import ddp_refusal, launcher_config
from dpocc.data import OccupancyDataModule
from dpocc.errors import ConfigError, one_line_errors
from dpocc.forecaster import METRIC_NAMES, OccupancyForecaster
from dpocc.guards import FiniteWeightsGuard
from dpocc.shards import ShardError, empty_splits, load_manifest
from dpocc.threads import ThreadTunerCallback, configure_threads

__all__ = [
    "ConfigError",
    "build",
    "load_init_weights",
    "main",
    "objective_value",
    "train",
    "validate_config",
]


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


def _grid_shape(manifest: dict[str, Any]) -> tuple[int, int] | None:
    grid = manifest.get("grid", {})
    for keys in (("height", "width"), ("rows", "cols"), ("size_y", "size_x")):
        if all(k in grid for k in keys):
            return int(grid[keys[0]]), int(grid[keys[1]])
    size = grid.get("size") or grid.get("shape")
    if isinstance(size, int):
        return size, size
    if isinstance(size, list | tuple) and len(size) == 2:
        return int(size[0]), int(size[1])
    return None


def validate_config(cfg: DictConfig) -> dict[str, Any]:
    """Fail before any work on a bad config; return the dataset manifest.

    Raises:
        ConfigError: naming the field, its value and what is allowed.
        ShardError: when ``data.root`` holds no valid dataset.
    """
    alpha = cfg.loss.alpha
    if not isinstance(alpha, int | float) or alpha < 0 or not math.isfinite(alpha):
        raise ConfigError(f"loss.alpha must be a finite number >= 0, got {alpha!r}")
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
    shape = _grid_shape(manifest)
    if shape is not None:
        _fit_model_to_grid(cfg, shape, root)
    model_cfg = OmegaConf.to_container(cfg.model, resolve=True)
    down = _model_downsampling(model_cfg)
    if shape is not None and down > 1 and (shape[0] % down or shape[1] % down):
        raise ConfigError(
            f"grid {shape[0]}x{shape[1]} of {root} is not divisible by the downsampling factor "
            f"{down} of model={model_cfg.get('_target_')}; use a grid whose size is a multiple "
            f"of {down} or a model with fewer layers"
        )
    needed = ("train", "val", "test") if cfg.get("test_after_fit", True) else ("train", "val")
    for split, reason in empty_splits(manifest).items():
        if split in needed:
            raise ShardError(f"data.root={root}: the {split} split has no windows: {reason}")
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
    ckpt = torch.load(path, map_location="cpu", weights_only=False)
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


def _instantiate_dict(group: DictConfig | None) -> list[Any]:
    if not group:
        return []
    return [hydra.utils.instantiate(v) for v in group.values() if v is not None]


def build(cfg: DictConfig) -> tuple[OccupancyDataModule, OccupancyForecaster, L.Trainer]:
    """Validate ``cfg`` (:func:`validate_config`), then build the DataModule, the LightningModule
    and the Trainer."""
    validate_config(cfg)
    datamodule: OccupancyDataModule = hydra.utils.instantiate(cfg.data)
    module = OccupancyForecaster(
        net=OmegaConf.to_container(cfg.model, resolve=True),
        sequence_length=cfg.stage.sequence_length,
        extrap_start=cfg.stage.extrap_start,
        alpha=cfg.loss.alpha,
        masked_weight=cfg.loss.masked_weight,
        lr=cfg.stage.lr,
        train_fusion_normalized=cfg.loss.train_fusion_normalized,
        eval_fusion_normalized=cfg.loss.eval_fusion_normalized,
        figure_every_n_epochs=cfg.figure_every_n_epochs,
    )
    if cfg.get("init_from"):
        load_init_weights(module, cfg.init_from)
    callbacks = [*_instantiate_dict(cfg.get("callbacks")), FiniteWeightsGuard()]
    threads = cfg.get("threads", "auto")
    if threads == "auto":
        callbacks.append(ThreadTunerCallback())
    else:
        configure_threads(threads)
    trainer = hydra.utils.instantiate(
        cfg.trainer,
        callbacks=callbacks,
        logger=_instantiate_dict(cfg.get("logger")) or False,
        default_root_dir=str(cfg.run_dir),
    )
    return datamodule, module, trainer


def train(cfg: DictConfig) -> dict[str, Any]:
    """Validate, train, test and write ``metrics.json``; return its content."""
    L.seed_everything(int(cfg.seed), workers=True, verbose=False)  # stderr: errors alone
    datamodule, module, trainer = build(cfg)  # validates the config first
    run_dir = Path(str(cfg.run_dir))
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config.yaml").write_text(OmegaConf.to_yaml(cfg, resolve=True))
    trainer.fit(module, datamodule=datamodule, ckpt_path=cfg.get("ckpt_path"))
    ckpt_cb = trainer.checkpoint_callback
    best = getattr(ckpt_cb, "best_model_path", "") or None
    if cfg.get("test_after_fit", True) and not trainer.interrupted:
        trainer.test(
            module, datamodule=datamodule, ckpt_path=best or None, weights_only=False, verbose=False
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
        "best_checkpoint": best,
        "last_checkpoint": str(Path(ckpt_cb.dirpath) / "last.ckpt") if ckpt_cb else None,
        "interrupted": bool(trainer.interrupted),
        **module.results,
    }
    (run_dir / "metrics.json").write_text(json.dumps(summary, indent=2))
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


@hydra.main(version_base="1.3", config_path=CONF_PATH, config_name="train")
def main(cfg: DictConfig) -> float | None:
    """Hydra entry point; returns the validation metric that ``objective`` names (for
    sweepers: ``hydra/sweeper=optuna`` minimises it)."""
    job = None
    if _is_multirun():
        job = f"job {HydraConfig.get().job.num} ({HydraConfig.get().job.override_dirname})"
    with one_line_errors("dpocc.train", job):
        summary = train(cfg)
        return objective_value(summary, cfg.get("objective", DEFAULT_OBJECTIVE))


if __name__ == "__main__":
    main()
