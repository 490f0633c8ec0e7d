"""Checking every shard of a dataset at once, and its command line.

``python -m dpocc.shards verify DATASET`` (or ``dpocc-verify DATASET``) checks every shard of a
dataset (as :class:`~dpocc.shards.dataset.ShardDataset` does when it opens one) and prints what
is broken. Importing this module does not import torch.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from dpocc.shards.format import ARRAYS, SPLITS, ShardError, _check_frames, _open_checked
from dpocc.shards.manifest import load_manifest
from dpocc.shards.splits import empty_splits

__all__ = ["main", "verify_dataset", "verify_main", "verify_segments"]


def verify_segments(
    root: str | Path, verify: str = "checksum"
) -> Iterator[tuple[str, list[str], dict[str, Any]]]:
    """Check every segment of a dataset (as :class:`ShardDataset` does when it opens one).

    Yields:
        ``(segment, problems, record)`` per segment of the manifest, in its order; ``problems``
        lists one message per broken file (empty when the segment is sound).

    Raises:
        ShardError: when the manifest itself is missing or broken.
    """
    root = Path(root)
    man = load_manifest(root)
    grid = (int(man["grid"]["height"]), int(man["grid"]["width"]))
    for name, rec in man["segments"].items():
        record = {"name": name, **rec}
        problems: list[str] = []
        arrays: dict[str, np.ndarray] = {}
        for key in ARRAYS:
            try:
                arrays[key] = _open_checked(root, record, key, verify)
            except ShardError as exc:
                problems.append(str(exc))
        if not problems:
            try:
                _check_frames(root, record, *(arrays[k] for k in ARRAYS), grid)
            except ShardError as exc:
                problems.append(str(exc))
        yield name, problems, record


def verify_dataset(root: str | Path, verify: str = "checksum") -> dict[str, str]:
    """Check every segment of a dataset (:func:`verify_segments`).

    Returns:
        ``{segment: problem}`` for the broken segments (empty when all are sound); the problems
        of several files of a segment are joined by ``"; "``.
    """
    return {
        name: "; ".join(problems) for name, problems, _ in verify_segments(root, verify) if problems
    }


# --------------------------------------------------------------------------- command line


def _verify_command(root: Path, verify: str) -> int:
    import time

    t0 = time.perf_counter()
    broken = frames = size = 0
    names = 0
    for name, problems, record in verify_segments(root, verify):
        names += 1
        frames += int(record["frames"])
        size += sum(int(info["bytes"]) for info in record["files"].values())
        if problems:
            broken += 1
            print(f"BROKEN {name}", flush=True)
            for problem in problems:
                print(f"  {problem}", flush=True)
    checks = "sizes, headers, CRC-32 checksums and values"
    if verify == "size":
        checks = "sizes, headers and values"
    man = load_manifest(root)
    empty = empty_splits(man)
    for split, reason in empty.items():
        print(f"EMPTY {split} split: {reason}")
    verdict = f"{broken} broken" if broken else "all sound"
    print(
        f"{root}: {names} segments, {frames} frames, {size / 1e6:.1f} MB; {checks} checked in "
        f"{time.perf_counter() - t0:.1f} s: {verdict}; windows: "
        + ", ".join(f"{k} {man['counts'][k]}" for k in SPLITS)
    )
    return 1 if broken else 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m dpocc.shards verify DATASET``: check every shard, print what is broken.

    Returns (and exits with) 0 when every segment is sound, 1 otherwise.
    """
    import argparse

    from dpocc.errors import one_line_errors

    p = argparse.ArgumentParser(
        prog="python -m dpocc.shards", description="Tools for eOGM datasets."
    )
    sub = p.add_subparsers(dest="command", required=True)
    v = sub.add_parser(
        "verify",
        help="check every shard of a dataset (size, header, checksum, values)",
        description="Check every shard of a dataset: file sizes, .npy headers, CRC-32 checksums "
        "and values (finite masses with m(O), m(F) >= 0 and m(O) + m(F) <= 1, masks of 0 and 1, "
        "finite poses). Prints each broken segment and its files; exits with 1 if any is broken.",
    )
    v.add_argument("dataset", type=Path, help="dataset directory (with manifest.json)")
    v.add_argument(
        "--size",
        action="store_true",
        help="skip the CRC-32 checksums (sizes, headers and values only)",
    )
    args = p.parse_args(argv)
    with one_line_errors("dpocc.shards verify"):
        return _verify_command(args.dataset, "size" if args.size else "checksum")
    return 1  # not reached


def verify_main(argv: Sequence[str] | None = None) -> int:
    """``dpocc-verify DATASET``: :func:`main` with the ``verify`` command."""
    import sys

    return main(["verify", *(sys.argv[1:] if argv is None else argv)])
