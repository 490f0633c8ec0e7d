"""The split by segment and the window policy (docs/decisions.md, "Sequences and splits").

The split is by segment (:func:`assign_splits`, a seeded shuffle); a training window lies inside
a run of at least ``min_run`` consecutive frames with a non-empty dynamic mask
(:func:`train_windows`); validation windows overlap (``stride``); test windows do not (stride =
sequence length, :func:`eval_windows`). :func:`empty_splits` says why a split has no window.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from dpocc.shards.format import SPLITS, ShardError

__all__ = ["assign_splits", "empty_splits", "eval_windows", "train_windows"]


def assign_splits(
    names: Sequence[str], fractions: Mapping[str, float], seed: int
) -> dict[str, list[str]]:
    """Split segments by a seeded shuffle.

    Segment counts are ``round(fraction * n)`` for val and test (at least one each when its
    fraction is positive and there are enough segments) and the rest for train. Each split keeps
    the segments in their source order.

    Raises:
        ShardError: when the fractions are not three values in [0, 1] summing to 1.
    """
    fr = dict(fractions)
    if set(fr) != set(SPLITS):
        raise ShardError(
            f"dataset.split.fractions must have exactly the keys {list(SPLITS)}, got {sorted(fr)}"
        )
    for k, v in fr.items():
        if not isinstance(v, int | float) or not 0.0 <= float(v) <= 1.0:
            raise ShardError(f"dataset.split.fractions.{k} must lie in [0, 1], got {v!r}")
    total = sum(float(v) for v in fr.values())
    if abs(total - 1.0) > 1e-6:
        raise ShardError(f"dataset.split.fractions must sum to 1, got {total:g} ({fr})")
    n = len(names)
    counts = {k: round(float(fr[k]) * n) for k in ("val", "test")}
    positive = [k for k in SPLITS if fr[k] > 0]
    if n >= len(positive):
        for k in ("val", "test"):
            if fr[k] > 0 and counts[k] == 0:
                counts[k] = 1
    while counts["val"] + counts["test"] > n:
        big = max(("val", "test"), key=lambda k: counts[k])
        counts[big] -= 1
    counts["train"] = n - counts["val"] - counts["test"]
    if fr["train"] > 0 and counts["train"] == 0 and n >= len(positive):
        big = max(("val", "test"), key=lambda k: counts[k])
        counts[big] -= 1
        counts["train"] += 1
    order = np.random.default_rng(int(seed)).permutation(n)
    shuffled = [sorted(names)[i] for i in order]
    chosen = {
        "train": set(shuffled[: counts["train"]]),
        "val": set(shuffled[counts["train"] : counts["train"] + counts["val"]]),
        "test": set(shuffled[counts["train"] + counts["val"] :]),
    }
    return {k: [s for s in names if s in chosen[k]] for k in SPLITS}


def train_windows(mask_cells: Sequence[int], length: int, stride: int, min_run: int) -> list[int]:
    """Window starts inside runs of consecutive frames with a non-empty mask.

    Args:
        mask_cells: per-frame number of dynamic-mask cells.
        length: window length (frames).
        stride: distance between window starts within a run.
        min_run: shortest run kept (the released code's 20, the sequence length).

    Returns:
        Sorted window starts; no window crosses a run's end.
    """
    starts: list[int] = []
    dyn = np.asarray(mask_cells) > 0
    f = len(dyn)
    i = 0
    while i < f:
        if not dyn[i]:
            i += 1
            continue
        j = i
        while j < f and dyn[j]:
            j += 1
        if j - i >= max(min_run, length):
            starts.extend(range(i, j - length + 1, stride))
        i = j
    return starts


def eval_windows(frames: int, length: int, stride: int) -> list[int]:
    """Window starts ``0, stride, 2 stride, ...`` of windows that fit in ``frames``."""
    return list(range(0, frames - length + 1, stride)) if frames >= length else []


def _longest_run(mask_cells: Sequence[int]) -> int:
    longest = run = 0
    for cells in mask_cells:
        run = run + 1 if cells > 0 else 0
        longest = max(longest, run)
    return longest


def empty_splits(manifest: Mapping[str, Any]) -> dict[str, str]:
    """Why the splits without windows have none.

    Args:
        manifest: a dataset manifest (:func:`build_manifest`, :func:`load_manifest`).

    Returns:
        ``{split: reason}`` for each split with no window, e.g. ``"its 2 segments (30 frames
        each) have no run of 20 consecutive frames with moving objects (the longest: 11) ..."``.
    """
    length = int(manifest["sequence_length"])
    dataset = dict((manifest.get("settings") or {}).get("dataset") or {})
    min_run = (dataset.get("train") or {}).get("min_run") or length
    need = max(int(min_run), length)
    segments = manifest["segments"]
    out: dict[str, str] = {}
    for split in SPLITS:
        if manifest["splits"][split]["windows"]:
            continue
        names = manifest["splits"][split]["segments"]
        if not names:
            fractions = (dataset.get("split") or {}).get("fractions")
            how = f" with the split fractions {dict(fractions)}" if fractions else ""
            out[split] = f"no segment of the {len(segments)} is assigned to it{how}"
            continue
        frames = sorted({int(segments[n]["frames"]) for n in names})
        many = len(names) > 1
        if len(frames) > 1:
            each = f"{frames[0]}-{frames[-1]} frames"
        else:
            each = f"{frames[0]} frames each" if many else f"{frames[0]} frames"
        have = f"its {len(names)} segment{'s' if many else ''} ({each})"
        if split == "train":
            longest = max(_longest_run(segments[n]["mask_cells"]) for n in names)
            out[split] = (
                f"{have} {'have' if many else 'has'} no run of {need} consecutive frames with "
                f"moving objects (the longest: {longest}; a training window needs "
                f"max(dataset.train.min_run, sequence_length) = {need}): generate more or longer "
                f"segments, or a larger grid"
            )
        else:
            out[split] = (
                f"{have} {'are' if many else 'is'} shorter than the sequence length {length}"
            )
    return out
