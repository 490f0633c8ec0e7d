"""The layout of a training run's directory, in one place: what :mod:`dpocc.train` writes and
what :mod:`dpocc.evaluate`, :mod:`dpocc.report`, :mod:`dpocc.sweeps`, :mod:`dpocc.resume`,
:mod:`dpocc.labels` and :mod:`dpocc.pipeline` read.

::

    <run>/config.yaml         the resolved config (written after the first training step)
    <run>/overrides.yaml      the command line's overrides (what names the run in reports)
    <run>/checkpoints/        best-epochNNN.ckpt (by val/mse), last.ckpt, interrupted.ckpt
    <run>/tb/, <run>/csv/     TensorBoard events, CSV metrics (logger=all)
    <run>/metrics.json        the summary, written when the run finishes
    <run>/test_windows.npz    each test window's metrics (dpocc.paired), just before it
    <run>/eval/<split>_metrics.json, .csv, <split>_windows.npz   python -m dpocc.evaluate <run>

The checkpoint callbacks' folder and file names are config values
(``dpocc/conf/callbacks/default.yaml``: ``${run_dir}/checkpoints``, ``last``, ``interrupted``).
"""

from __future__ import annotations

import json
from pathlib import Path

__all__ = [
    "CHECKPOINTS",
    "CONFIG",
    "EVAL",
    "INTERRUPTED",
    "LAST",
    "METRICS",
    "OVERRIDES",
    "RUN_FILES",
    "eval_metrics",
    "find_checkpoint",
]

CONFIG = "config.yaml"
OVERRIDES = "overrides.yaml"
METRICS = "metrics.json"
CHECKPOINTS = "checkpoints"
LAST = "last.ckpt"
INTERRUPTED = "interrupted.ckpt"
EVAL = "eval"
# What makes a directory hold a run (a new run is refused there).
RUN_FILES = (CONFIG, OVERRIDES, CHECKPOINTS, "tb", "csv", METRICS)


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
