"""``python -m dpocc.predict <run> --data <dataset> --out predictions.npz``: a trained network's
predicted eOGMs for every window of a dataset's split, to use outside dpocc (planning, another
metric, figures of your own).

The run's best checkpoint (or ``--checkpoint``) predicts each window of the split the way the
evaluation does (:meth:`dpocc.forecaster.OccupancyForecaster.predict_masses`: ``--extrap-start``
input frames, default the paper's 5, then the rest recursively). The grid of the dataset must be
the one the network was trained on. The ``.npz`` (written atomically) holds:

- ``masses``: ``(N, T, 2, H, W)`` float16, the predicted ``m(O), m(F)`` of the ``T`` predicted
  frames of each of the ``N`` windows (``m(Θ) = 1 - m(O) - m(F)``);
- ``segments`` ``(N,)`` str and ``starts`` ``(N,)`` int64: each window's segment and first frame;
- ``meta``: JSON text, the run, checkpoint, network, split, ``extrap_start``, the seconds per
  frame and the dataset's identity (:func:`dpocc.identity.dataset_identity`).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from dpocc.errors import ConfigError, one_line_errors
from dpocc.evaluate import PAPER_EXTRAP_START, STEP_SECONDS

__all__ = ["main", "predict_windows"]


def predict_windows(
    run_dir: str | Path,
    data_root: str | Path | None = None,
    *,
    split: str = "test",
    checkpoint: str = "best",
    extrap_start: int = PAPER_EXTRAP_START,
    batch_size: int = 8,
    limit: int | None = None,
) -> dict[str, Any]:
    """The predictions of a run's network on a split (module docstring), as the arrays of the
    ``.npz`` and ``meta`` as a dict.

    Args:
        run_dir: a training run directory.
        data_root: the dataset (default: the run's own ``data.root``).
        split: ``train``, ``val`` or ``test``.
        checkpoint: ``best``, ``last`` or a checkpoint file.
        extrap_start: input frames per window; the rest are predicted recursively.
        batch_size: windows per forward pass.
        limit: predict only the first ``limit`` windows.

    Raises:
        ConfigError: not a run directory, or a grid other than the network's.
    """
    import torch
    from omegaconf import OmegaConf

    from dpocc import rundir
    from dpocc.forecaster import load_forecaster
    from dpocc.identity import dataset_identity
    from dpocc.shards import ShardDataset

    run = Path(run_dir)
    config = run / rundir.CONFIG
    if not config.is_file():
        raise ConfigError(f"{run}: no {rundir.CONFIG}; is this a dpocc training run directory?")
    cfg = OmegaConf.load(config)
    root = Path(str(data_root or cfg.data.root))
    ckpt = rundir.find_checkpoint(run, checkpoint)
    module = load_forecaster(ckpt)
    module.configure_evaluation(extrap_start)
    module.eval()
    ds = ShardDataset(root, split=split)
    trained = (cfg.model.get("height"), cfg.model.get("width"))
    grid = tuple(int(x) for x in ds[0]["masses"].shape[-2:]) if len(ds) else None
    if grid is not None and None not in trained and tuple(trained) != grid:
        raise ConfigError(
            f"{root}: a {grid[0]}x{grid[1]} grid; the network of {run} was trained on "
            f"{trained[0]}x{trained[1]}"
        )
    count = len(ds) if limit is None else min(limit, len(ds))
    masses, segments, starts = [], [], []
    with torch.no_grad():
        for first in range(0, count, batch_size):
            items = [ds[i] for i in range(first, min(first + batch_size, count))]
            batch = {k: torch.stack([it[k] for it in items]) for k in ("masses", "mask")}
            masses.append(module.predict_masses(batch).to(torch.float16).numpy())
            segments += [it["segment"] for it in items]
            starts += [int(it["start"]) for it in items]
            print(f"\r{len(starts)} / {count} windows", end="", file=sys.stderr, flush=True)
    print(file=sys.stderr)
    meta = {
        "run_dir": str(run.absolute()),
        "checkpoint": str(ckpt),
        "model": type(module.net).__name__,
        "split": split,
        "extrap_start": extrap_start,
        "step_seconds": STEP_SECONDS,
        "dataset": dataset_identity(root),
    }
    empty = np.zeros((0, module.horizon, 2, 0, 0), np.float16)
    return {
        "masses": np.concatenate(masses) if masses else empty,
        "segments": np.asarray(segments, dtype=str),
        "starts": np.asarray(starts, dtype=np.int64),
        "meta": meta,
    }


def save_predictions(path: str | Path, predictions: dict[str, Any]) -> Path:
    """Write :func:`predict_windows`'s result to ``path`` (``.npz``, compressed, atomically)."""
    from dpocc.atomic import atomic_write

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {k: v for k, v in predictions.items() if k != "meta"}
    with atomic_write(path, "wb") as fh:
        np.savez_compressed(fh, **arrays, meta=np.asarray(json.dumps(predictions["meta"])))
    return path


def main(argv: Sequence[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m dpocc.predict", description=__doc__.split("\n")[0])
    p.add_argument("run", type=Path, help="a training run directory")
    p.add_argument("--data", type=Path, default=None, help="dataset (default: the run's own)")
    p.add_argument("--split", default="test", choices=["train", "val", "test"])
    p.add_argument("--checkpoint", default="best", help="best, last or a checkpoint file")
    p.add_argument("--extrap-start", type=int, default=PAPER_EXTRAP_START)
    p.add_argument("--limit", type=int, default=None, help="only the first N windows")
    p.add_argument("--out", type=Path, default=Path("predictions.npz"))
    args = p.parse_args(argv)
    with one_line_errors("dpocc.predict"):
        out = save_predictions(
            args.out,
            predict_windows(
                args.run,
                args.data,
                split=args.split,
                checkpoint=args.checkpoint,
                extrap_start=args.extrap_start,
                limit=args.limit,
            ),
        )
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
