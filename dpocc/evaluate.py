"""Evaluate a trained run on the test split: ``python -m dpocc.evaluate RUN_DIR``.

The run's own ``config.yaml`` and checkpoint define everything (model, data, sequence length);
nothing is retyped. Evaluation is recursive, as in the paper's Table I (SPEC section 7): 5 input
frames and 15 predicted, unless ``--extrap-start`` says otherwise. The double prong's fusion is
renormalized. Results go to ``RUN_DIR/eval/<split>_metrics.json`` and ``.csv``: per-step and
averaged MSE, dynamic MSE, dynamic-cell MSE and IS, each with its standard error.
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

from dpocc.forecaster import METRIC_NAMES, OccupancyForecaster

__all__ = ["evaluate_run", "find_checkpoint", "main"]

PAPER_EXTRAP_START = 5  # SPEC section 4: 5 input frames, 15 predicted


def find_checkpoint(run_dir: Path, which: str = "best") -> Path:
    """Resolve ``best``, ``last`` or a path to a checkpoint file of ``run_dir``."""
    if which not in ("best", "last"):
        path = Path(which)
        if not path.is_file():
            raise FileNotFoundError(f"--checkpoint {path}: no such file")
        return path
    ckpt_dir = run_dir / "checkpoints"
    if which == "best":
        metrics = run_dir / "metrics.json"
        if metrics.is_file():
            best = json.loads(metrics.read_text()).get("best_checkpoint")
            if best and Path(best).is_file():
                return Path(best)
        candidates = sorted(ckpt_dir.glob("best-*.ckpt"))
        if candidates:
            return candidates[-1]
    last = ckpt_dir / "last.ckpt"
    if last.is_file():
        return last
    raise FileNotFoundError(f"{run_dir}: no {which} checkpoint under {ckpt_dir}")


def _write_csv(path: Path, results: dict[str, Any], step_seconds: float) -> None:
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["step", "time_s", *[f"{m}{s}" for m in METRIC_NAMES for s in ("", "_se")]])
        horizon = len(results[METRIC_NAMES[0]]["per_step"])
        for k in range(horizon):
            row: list[Any] = [k + 1, round((k + 1) * step_seconds, 3)]
            for m in METRIC_NAMES:
                row += [results[m]["per_step"][k], results[m]["per_step_se"][k]]
            w.writerow(row)
        w.writerow(["mean", "", *[results[m][s] for m in METRIC_NAMES for s in ("mean", "se")]])


def evaluate_run(
    run_dir: str | Path,
    *,
    checkpoint: str = "best",
    split: str = "test",
    data_root: str | None = None,
    extrap_start: int | None = PAPER_EXTRAP_START,
    batch_size: int | None = None,
    accelerator: str = "auto",
    step_seconds: float = 0.1,
) -> dict[str, Any]:
    """Evaluate one run; write and return its results.

    Args:
        run_dir: a training run directory (holds ``config.yaml`` and ``checkpoints/``).
        checkpoint: ``best``, ``last`` or a checkpoint path.
        split: ``test`` or ``val``.
        data_root: dataset directory; defaults to the run's ``data.root``.
        extrap_start: first recursively predicted frame (SPEC: 5); None for teacher forcing.
        batch_size: evaluation batch size; defaults to the run's.
        accelerator: Lightning accelerator (``auto``, ``cpu``, ``gpu``).
        step_seconds: time between frames (10 Hz: 0.1 s), for the CSV's time column.

    Returns:
        ``{"run_dir", "checkpoint", "model", "parameters", "split", "extrap_start", metric: {...}}``
        with, per metric, ``mean``, ``se``, ``per_step``, ``per_step_se``, ``count``.
    """
    run_dir = Path(run_dir)
    cfg_path = run_dir / "config.yaml"
    if not cfg_path.is_file():
        raise FileNotFoundError(
            f"{run_dir}: no config.yaml; is this a dpocc training run directory?"
        )
    if split not in ("test", "val"):
        raise ValueError(f"split must be 'test' or 'val', got {split!r}")
    cfg = OmegaConf.load(cfg_path)
    ckpt = find_checkpoint(run_dir, checkpoint)
    module = OccupancyForecaster.load_from_checkpoint(ckpt, map_location="cpu", weights_only=False)
    module.configure_evaluation(extrap_start)
    overrides: dict[str, Any] = {"num_workers": 0}
    if data_root is not None:
        overrides["root"] = data_root
    if batch_size is not None:
        overrides["eval_batch_size"] = batch_size
    datamodule = hydra.utils.instantiate(cfg.data, **overrides)
    trainer = L.Trainer(
        accelerator=accelerator,
        devices=1,
        logger=False,
        enable_checkpointing=False,
        enable_model_summary=False,
        precision=cfg.trainer.get("precision", "32-true") if accelerator != "cpu" else "32-true",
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
        **metrics,
    }
    out = run_dir / "eval"
    out.mkdir(exist_ok=True)
    (out / f"{split}_metrics.json").write_text(json.dumps(results, indent=2))
    _write_csv(out / f"{split}_metrics.csv", metrics, step_seconds)
    return results


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m dpocc.evaluate", description=__doc__.split("\n")[0])
    p.add_argument("runs", nargs="+", type=Path, help="training run directories")
    p.add_argument("--checkpoint", default="best", help="best, last or a .ckpt path")
    p.add_argument("--split", default="test", choices=["test", "val"])
    p.add_argument("--data-root", default=None, help="dataset directory (default: the run's)")
    p.add_argument(
        "--extrap-start",
        type=int,
        default=PAPER_EXTRAP_START,
        help="first recursively predicted frame; -1 for teacher forcing (default: 5)",
    )
    p.add_argument("--batch-size", type=int, default=None)
    p.add_argument("--accelerator", default="auto")
    args = p.parse_args(argv)
    extrap = None if args.extrap_start < 0 else args.extrap_start
    for run in args.runs:
        res = evaluate_run(
            run,
            checkpoint=args.checkpoint,
            split=args.split,
            data_root=args.data_root,
            extrap_start=extrap,
            batch_size=args.batch_size,
            accelerator=args.accelerator,
        )
        summary = "  ".join(f"{m}={res[m]['mean']:.5g}±{res[m]['se']:.2g}" for m in METRIC_NAMES)
        print(f"{run}: {res['model']}  {summary}  -> {run / 'eval'}")


if __name__ == "__main__":
    main()
