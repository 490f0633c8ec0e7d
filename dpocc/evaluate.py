"""Evaluate a trained run on the test split: ``python -m dpocc.evaluate RUN_DIR``.

A baseline (:mod:`dpocc.baselines`) is scored on the same windows by the same metric code:
``python -m dpocc.evaluate --baseline persistence --data DATASET --out DIR`` writes
``DIR/<split>_metrics.json`` and ``.csv`` with the same keys (``model`` is the baseline's name,
``parameters`` 0, ``checkpoint`` null).

The run's own ``config.yaml`` and checkpoint define everything (model, data, sequence length);
nothing is retyped. Evaluation is recursive, as in the paper's Table I (docs/decisions.md,
"Evaluation protocol"): 5 input frames and 15 predicted, unless ``--extrap-start`` says otherwise.
The double prong's fusion is renormalized. Results go to ``RUN_DIR/eval/<split>_metrics.json`` and
``.csv``: per-step and averaged MSE, dynamic MSE, dynamic-cell MSE and IS, each with its standard
error. Beside each ``<split>_metrics.json`` goes ``<split>_windows.npz``: every window's value of
every metric at every predicted step, with the window's segment and first frame
(:mod:`dpocc.paired`), from which ``python -m dpocc.report`` computes paired differences.

Each result records its ``dataset`` (:func:`dpocc.identity.dataset_identity`: the dataset's
root, its manifest's ``config_hash`` and its grid), in the JSON and in the meta of the
``.npz``. ``--out DIR`` puts a run's results into ``DIR`` instead of ``RUN_DIR/eval``. A result
directory whose ``<split>_metrics.json`` records another dataset is refused before anything is
evaluated (one line naming both datasets): evaluate on another dataset with ``--out`` of its
own. The same dataset again replaces the results.

Each result also carries its ``cost`` (:mod:`dpocc.cost`): the parameters, the FLOPs of one
forward pass of one window, and the windows per second of the forward pass alone over the scored
windows, with the machine (CPU model or CUDA device), its thread count and torch's version.

Every result file is written whole or not at all (:mod:`dpocc.atomic`): a full disk or a
read-only directory ends the command with one line naming the file, the earlier version of it
kept unchanged and no temporary file left; the same command again, once there is space, writes
them all.
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path
from typing import Any

import hydra
import lightning as L
from omegaconf import OmegaConf

from dpocc import identity, paired, rundir
from dpocc.atomic import atomic_write, storage_errors, write_text
from dpocc.cost import CostMeter, ForwardTimer, cost_record, count_flops
from dpocc.errors import ConfigError, one_line_errors
from dpocc.forecaster import load_forecaster
from dpocc.metrics import (
    METRIC_NAMES,
    OCCUPANCY_NAMES,
    metric_results,
    metric_set,
    score_batch,
    window_values,
)
from dpocc.precision import resolve_precision
from dpocc.quiet import quiet_lightning
from dpocc.rundir import find_checkpoint

# Seconds between frames: 10 Hz, Waymo's LiDAR rate and the simulator's.
STEP_SECONDS = 0.1

__all__ = ["WindowIds", "evaluate_baseline", "evaluate_run", "main", "write_windows"]

PAPER_EXTRAP_START = 5  # 5 input frames, 15 predicted (docs/decisions.md, "Window length")


class WindowIds(L.Callback):
    """Records the identity (``segment``, ``start``) of every test window, in batch order: the
    order in which a test metric set built with ``record_windows=True`` records their values
    (one process; the test loader is sequential)."""

    def __init__(self) -> None:
        self.segments: list[str] = []
        self.starts: list[int] = []

    def on_test_batch_end(self, trainer, pl_module, outputs, batch, batch_idx, dataloader_idx=0):
        self.segments += [str(s) for s in batch["segment"]]
        self.starts += [int(s) for s in batch["start"]]


def write_windows(
    path: Path,
    segments: list[str],
    starts: list[int],
    metrics: Any,
    meta: dict[str, Any],
) -> None:
    """Write the per-window values recorded by ``metrics`` (a :func:`metric_set` with
    ``record_windows=True``) and the windows' identities to ``path`` atomically, and clear
    the recording."""
    values = window_values(metrics)
    n = len(starts)
    if any(v.shape[0] != n for v in values.values()):
        raise RuntimeError(
            f"{n} window identities for {[v.shape[0] for v in values.values()]} recorded windows"
        )
    paired.save_windows(path, segments, starts, values, meta)
    for name in METRIC_NAMES:
        metrics[name].clear_windows()


def _write_csv(path: Path, results: dict[str, Any], step_seconds: float) -> None:
    names = [*METRIC_NAMES, *(m for m in OCCUPANCY_NAMES if m in results)]
    with atomic_write(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["step", "time_s", *[f"{m}{s}" for m in names for s in ("", "_se")]])
        horizon = len(results[METRIC_NAMES[0]]["per_step"])
        for k in range(horizon):
            row: list[Any] = [k + 1, round((k + 1) * step_seconds, 3)]
            for m in names:
                row += [results[m]["per_step"][k], results[m]["per_step_se"][k]]
            w.writerow(row)
        w.writerow(["mean", "", *[results[m][s] for m in names for s in ("mean", "se")]])


def evaluate_run(
    run_dir: str | Path,
    *,
    checkpoint: str = "best",
    split: str = "test",
    data_root: str | None = None,
    extrap_start: int | None = PAPER_EXTRAP_START,
    batch_size: int | None = None,
    accelerator: str = "auto",
    step_seconds: float = STEP_SECONDS,
    precision: str | None = None,
    out_dir: str | Path | None = None,
) -> dict[str, Any]:
    """Evaluate one run; write and return its results.

    Args:
        run_dir: a training run directory (holds ``config.yaml`` and ``checkpoints/``).
        checkpoint: ``best``, ``last`` or a checkpoint path.
        split: ``test`` or ``val``.
        data_root: dataset directory; defaults to the run's ``data.root``.
        extrap_start: first recursively predicted frame (the paper: 5); None for teacher forcing.
        batch_size: evaluation batch size; defaults to the run's.
        accelerator: Lightning accelerator (``auto``, ``cpu``, ``gpu``).
        step_seconds: time between frames (10 Hz: 0.1 s), for the CSV's time column.
        precision: Lightning precision of the evaluation, e.g. ``32-true``; None: the run's
            ``trainer.precision`` on an accelerator, ``32-true`` on the CPU.
        out_dir: where the results go; defaults to ``RUN_DIR/eval``.

    Returns:
        ``{"run_dir", "checkpoint", "model", "parameters", "split", "extrap_start", "dataset",
        "cost", metric: {...}}`` with ``dataset`` as :func:`dpocc.identity.dataset_identity`,
        ``cost`` as :func:`dpocc.cost.cost_record` and, per metric, ``mean``, ``se``,
        ``per_step``, ``per_step_se``, ``count``. Written to ``<out_dir>/<split>_metrics.json``
        and ``.csv``, and each window's values at each step to ``<split>_windows.npz``
        (:mod:`dpocc.paired`, its meta with the same ``dataset``).

    Raises:
        ConfigError: before anything is evaluated, when ``<out_dir>/<split>_metrics.json``
            holds results of another dataset (:func:`dpocc.identity.refuse_other_dataset`).
    """
    run_dir = Path(run_dir)
    cfg_path = run_dir / rundir.CONFIG
    if not cfg_path.is_file():
        raise FileNotFoundError(
            f"{run_dir}: no config.yaml; is this a dpocc training run directory?"
        )
    if split not in ("test", "val"):
        raise ConfigError(f"split must be 'test' or 'val', got {split!r}")
    cfg = OmegaConf.load(cfg_path)
    out = Path(out_dir) if out_dir is not None else run_dir / rundir.EVAL
    ckpt = find_checkpoint(run_dir, checkpoint)
    module = load_forecaster(ckpt)  # first: a refused file is reported before anything else
    dataset = identity.dataset_identity(data_root if data_root is not None else cfg.data.root)
    identity.refuse_other_dataset(out / f"{split}_metrics.json", dataset)
    module.configure_evaluation(extrap_start)
    module.test_metrics = metric_set(module.horizon, record_windows=True)
    ids = WindowIds()
    meter = CostMeter()
    overrides: dict[str, Any] = {"num_workers": 0}
    if data_root is not None:
        overrides["root"] = data_root
    if batch_size is not None:
        overrides["eval_batch_size"] = batch_size
    datamodule = hydra.utils.instantiate(cfg.data, **overrides)
    quiet_lightning()
    trainer = L.Trainer(
        accelerator=accelerator,
        devices=1,
        logger=False,
        enable_checkpointing=False,
        enable_model_summary=False,
        callbacks=[ids, meter],
        precision=precision
        or (
            resolve_precision(cfg.trainer.get("precision", "32-true"), accelerator)
            if accelerator != "cpu"
            else "32-true"
        ),
    )
    if split == "test":
        trainer.test(module, datamodule=datamodule, verbose=False)
    else:
        datamodule.setup("validate")
        trainer.test(module, dataloaders=datamodule.val_dataloader(), verbose=False)
    metrics = module.results["test"]
    results = {
        "run_dir": str(run_dir),
        "checkpoint": str(ckpt),
        "model": type(module.net).__name__,
        "parameters": sum(p.numel() for p in module.net.parameters()),
        "split": split,
        "extrap_start": extrap_start,
        "step_seconds": step_seconds,
        "dataset": dataset,
        "cost": meter.record(module),
        **metrics,
    }
    with storage_errors(out):
        out.mkdir(parents=True, exist_ok=True)
    meta = {k: results[k] for k in ("model", "split", "extrap_start", "checkpoint", "dataset")}
    # the windows first: a stop before the JSON leaves them unlike it, which the report refuses
    write_windows(
        paired.windows_path(out, split), ids.segments, ids.starts, module.test_metrics, meta
    )
    write_text(out / f"{split}_metrics.json", json.dumps(results, indent=2))
    _write_csv(out / f"{split}_metrics.csv", metrics, step_seconds)
    return results


def evaluate_baseline(
    name: str,
    data_root: str | Path,
    out_dir: str | Path,
    *,
    split: str = "test",
    extrap_start: int = PAPER_EXTRAP_START,
    batch_size: int = 16,
    step_seconds: float = STEP_SECONDS,
    limit: int | None = None,
) -> dict[str, Any]:
    """Score a baseline on a dataset's windows; write and return its results.

    The windows (``ShardDataset(data_root, split)``), the metrics and their accumulation are
    those of :func:`evaluate_run`.

    Args:
        name: a key of :data:`dpocc.baselines.BASELINES`.
        data_root: dataset directory (``manifest.json``, format version 2).
        out_dir: where ``<split>_metrics.json``, ``.csv`` and ``<split>_windows.npz`` (the
            per-window values, :mod:`dpocc.paired`) go (created).
        split: ``test`` or ``val``.
        extrap_start: number of input frames (the paper: 5); the rest of each window is predicted.
        batch_size: windows per batch (does not change the results).
        step_seconds: time between frames (10 Hz: 0.1 s), for the CSV's time column.

    Raises:
        ConfigError: before anything is scored, when ``<out_dir>/<split>_metrics.json`` holds
            results of another dataset (:func:`dpocc.identity.refuse_other_dataset`).

    Returns:
        The same keys as :func:`evaluate_run`: ``run_dir`` (``out_dir``), ``checkpoint`` (None),
        ``model`` (``name``), ``parameters`` (0), ``split``, ``extrap_start``, ``step_seconds``,
        ``dataset`` (:func:`dpocc.identity.dataset_identity`), ``cost``
        (:func:`dpocc.cost.cost_record`: FLOPs as the counter sees them, 0 for the baselines of
        :data:`dpocc.baselines.BASELINES`, which run NumPy or copies; windows per second of the
        baseline's function on the CPU) and one entry per metric.
    """
    import torch
    from torch.utils.data import DataLoader

    from dpocc.baselines import BASELINES, options_from_manifest
    from dpocc.shards import ShardDataset, ShardError

    if name not in BASELINES:
        raise ConfigError(f"unknown baseline {name!r}; known: {', '.join(BASELINES)}")
    if split not in ("test", "val"):
        raise ConfigError(f"split must be 'test' or 'val', got {split!r}")
    ds = ShardDataset(data_root, split=split)
    if len(ds) == 0:
        raise ShardError(f"{data_root}: the {split!r} split has no windows")
    if not 1 <= extrap_start < ds.sequence_length:
        raise ConfigError(
            f"extrap_start must satisfy 1 <= extrap_start < {ds.sequence_length} (the dataset's "
            f"sequence length), got {extrap_start}"
        )
    manifest, length = ds.manifest, ds.sequence_length  # a Subset has neither
    out = Path(out_dir)
    dataset = identity.dataset_identity(data_root, manifest)
    identity.refuse_other_dataset(out / f"{split}_metrics.json", dataset)
    if limit is not None and len(ds) > limit:
        ds = torch.utils.data.Subset(ds, range(int(limit)))
    grid, options = options_from_manifest(manifest)
    fn = BASELINES[name]
    metrics = metric_set(length - extrap_start, record_windows=True)
    loader = DataLoader(ds, batch_size=batch_size, shuffle=False, num_workers=0)
    segments: list[str] = []
    starts: list[int] = []
    timer = ForwardTimer()
    timed = timer.wrap(fn)
    flops = None
    with torch.no_grad():
        for batch in loader:
            segments += [str(s) for s in batch["segment"]]
            starts += [int(s) for s in batch["start"]]
            if flops is None:  # one window, once: 0 where the baseline is NumPy or copies
                one = {k: batch[k][:1] for k in ("masses", "poses", "mask")}
                flops = count_flops(
                    fn, one["masses"], one["poses"], grid, extrap_start, mask=one["mask"], **options
                )
            pred = timed(
                batch["masses"], batch["poses"], grid, extrap_start, mask=batch["mask"], **options
            )
            s = slice(extrap_start, None)
            score_batch(batch["masses"][:, s], batch["mask"][:, s], pred, metrics)
    res = metric_results(metrics)
    results = {
        "run_dir": str(out),
        "checkpoint": None,
        "model": name,
        "parameters": 0,
        "split": split,
        "extrap_start": extrap_start,
        "step_seconds": step_seconds,
        "dataset": dataset,
        "cost": cost_record(0, flops or 0, timer.seconds, timer.windows, "cpu", batch_size),
        **res,
    }
    with storage_errors(out):
        out.mkdir(parents=True, exist_ok=True)
    meta = {k: results[k] for k in ("model", "split", "extrap_start", "dataset")}
    write_windows(paired.windows_path(out, split), segments, starts, metrics, meta)
    write_text(out / f"{split}_metrics.json", json.dumps(results, indent=2))
    _write_csv(out / f"{split}_metrics.csv", res, step_seconds)
    return results


def _summary(res: dict[str, Any]) -> str:
    return "  ".join(f"{m}={res[m]['mean']:.5g}±{res[m]['se']:.2g}" for m in METRIC_NAMES)


def main(argv: list[str] | None = None) -> None:
    from dpocc.baselines import BASELINES

    p = argparse.ArgumentParser(
        prog="python -m dpocc.evaluate",
        description=__doc__.split("\n")[0],
        epilog="baselines: python -m dpocc.evaluate --baseline NAME --data DATASET --out DIR",
    )
    p.add_argument("runs", nargs="*", type=Path, help="training run directories")
    p.add_argument(
        "--baseline",
        choices=list(BASELINES),
        default=None,
        help="score this baseline instead of runs (needs --data and --out)",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="result directory (required with --baseline; a run's default: RUN_DIR/eval)",
    )
    p.add_argument("--checkpoint", default="best", help="best, last or a .ckpt path")
    p.add_argument("--split", default="test", choices=["test", "val"])
    p.add_argument(
        "--data-root",
        "--data",
        dest="data_root",
        default=None,
        help="dataset directory (default: the run's; required with --baseline)",
    )
    p.add_argument(
        "--extrap-start",
        type=int,
        default=PAPER_EXTRAP_START,
        help="first recursively predicted frame; -1 for teacher forcing (default: 5)",
    )
    p.add_argument("--batch-size", type=int, default=None)
    p.add_argument("--accelerator", default="auto")
    args = p.parse_args(argv)
    with one_line_errors("dpocc.evaluate"):
        _main(p, args)


def _main(p: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    if args.baseline is not None:
        if args.runs:
            p.error("give either run directories or --baseline, not both")
        if args.data_root is None or args.out is None:
            p.error("--baseline needs --data DATASET and --out DIR")
        if args.extrap_start < 1:
            p.error("--baseline needs --extrap-start >= 1 (baselines have no teacher forcing)")
        res = evaluate_baseline(
            args.baseline,
            args.data_root,
            args.out,
            split=args.split,
            extrap_start=args.extrap_start,
            batch_size=args.batch_size or 16,
        )
        print(f"{args.baseline}: {_summary(res)}  -> {args.out}")
        return
    if not args.runs:
        p.error("give training run directories, or --baseline NAME --data DATASET --out DIR")
    if args.out is not None and len(args.runs) > 1:
        p.error("--out takes one run directory (each run's default: RUN_DIR/eval/)")
    extrap = None if args.extrap_start < 0 else args.extrap_start
    for run in args.runs:
        out = args.out if args.out is not None else run / rundir.EVAL
        res = evaluate_run(
            run,
            checkpoint=args.checkpoint,
            split=args.split,
            data_root=args.data_root,
            extrap_start=extrap,
            batch_size=args.batch_size,
            accelerator=args.accelerator,
            out_dir=out,
        )
        print(f"{run}: {res['model']}  {_summary(res)}  -> {out}")


if __name__ == "__main__":
    main()
