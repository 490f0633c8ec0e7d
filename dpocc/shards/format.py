"""The on-disk layout of an eOGM dataset, its format version, and the checks of what is on disk.

Layout of a dataset directory (written by ``python -m dpocc.generate``)::

    manifest.json                      format, settings, config hash, segments, splits, windows
    segments/<segment>/masses.npy      (F, 2, H, W) float16  m(O), m(F) per frame
    segments/<segment>/mask.npy        (F, H, W) uint8       dynamic mask (0 / 1)
    segments/<segment>/poses.npy       (F, 4, 4) float64     world_from_vehicle per frame (m)
    segments/<segment>/segment.json    frames, timestamps, per-frame mask sizes, file sizes and
                                       CRC-32 checksums, the settings hash, statistics

:func:`check_segment` opens a segment's files memory-mapped and checks them against its record
(size, array header, checksum, values); a broken shard raises :class:`ShardError` naming the file
(and the frame, for a bad value). Valid values (:func:`check_values`): finite masses with
``m(O) >= 0``, ``m(F) >= 0``, ``m(O) + m(F) <= 1`` (within :data:`MASS_TOLERANCE`), a mask of 0
and 1, finite poses.

Importing this module does not import torch; the masses check imports it when it first runs (its
fast path sums the stored float16 with torch, see :func:`_check_masses`).
"""

from __future__ import annotations

import hashlib
import json
import re
import warnings
import zlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from dpocc.errors import DpoccError

__all__ = [
    "ARRAYS",
    "FORMAT",
    "FORMAT_VERSION",
    "MANIFEST_NAME",
    "MASS_TOLERANCE",
    "SEGMENTS_DIR",
    "SEGMENT_RECORD",
    "SPLITS",
    "ShardError",
    "check_segment",
    "check_values",
    "read_segment_record",
    "segment_dir_name",
]

FORMAT = "dpocc-eogm-shards"
FORMAT_VERSION = 2
"""Version 2 added ``poses.npy`` (the ego poses, for the ego-motion baseline)."""
MANIFEST_NAME = "manifest.json"
SEGMENTS_DIR = "segments"
SEGMENT_RECORD = "segment.json"
SPLITS = ("train", "val", "test")
ARRAYS = {"masses": "float16", "mask": "uint8", "poses": "float64"}


MASS_TOLERANCE = 2.0**-10
"""Slack of the mass bounds checked in shards: the float16 machine epsilon. Rounding valid masses
to float16 moves each by at most 2^-12 (below 1), so any valid mass stored to the nearest float16
passes; the generator's masses meet the bounds exactly (:func:`dpocc.eogm.to_float16_masses`)."""
_CHECK_CHUNK = 1 << 22  # values per chunk of the value check (8 MB of float16)


class ShardError(DpoccError, ValueError):
    """A dataset directory, manifest or shard is missing, broken or does not match."""


def segment_dir_name(name: str) -> str:
    """A file-system-safe, unique directory name for a segment name."""
    safe = re.sub(r"[^A-Za-z0-9._-]", "_", name).lstrip(".")
    if safe != name or not safe:
        safe = f"{safe[:80]}-{hashlib.sha256(name.encode()).hexdigest()[:8]}"
    return safe


def _file_crc32(path: Path) -> int:
    crc = 0
    with open(path, "rb") as f:
        while chunk := f.read(1 << 22):
            crc = zlib.crc32(chunk, crc)
    return crc & 0xFFFFFFFF


def read_segment_record(root: str | Path, name: str) -> dict[str, Any] | None:
    """The ``segment.json`` of a finished segment, or None when the segment is not written.

    Raises:
        ShardError: when the record exists but cannot be read.
    """
    path = Path(root) / SEGMENTS_DIR / segment_dir_name(name) / SEGMENT_RECORD
    if not path.exists():
        return None
    try:
        rec = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ShardError(f"{path}: unreadable segment record ({exc})") from None
    if not isinstance(rec, dict) or rec.get("name") != name or "files" not in rec:
        raise ShardError(f"{path}: not a segment record of segment {name!r}")
    return rec


def check_segment(
    root: str | Path,
    record: Mapping[str, Any],
    verify: str = "checksum",
    grid: tuple[int, int] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Check a segment's files against its record and their values (:func:`check_values`).

    Args:
        root: dataset directory.
        record: the segment's entry in the manifest (or its ``segment.json``), with ``name``.
        verify: ``"checksum"`` (size, header, CRC-32 and values) or ``"size"`` (size, header and
            values).
        grid: ``(H, W)`` the shards must have (the manifest's grid), or None.

    Returns:
        The memory-mapped ``masses``, ``mask`` and ``poses``.

    Raises:
        ShardError: naming the file and what is wrong.
    """
    if verify not in ("checksum", "size"):
        raise ValueError(f"verify must be 'checksum' or 'size', got {verify!r}")
    root = Path(root)
    masses, mask, poses = (_open_checked(root, record, key, verify) for key in ARRAYS)
    _check_frames(root, record, masses, mask, poses, grid)
    return masses, mask, poses


def _check_frames(
    root: Path,
    record: Mapping[str, Any],
    masses: np.ndarray,
    mask: np.ndarray,
    poses: np.ndarray,
    grid: tuple[int, int] | None,
) -> None:
    h, w = grid if grid is not None else masses.shape[2:]
    if masses.shape[1:] != (2, h, w) or mask.shape[1:] != (h, w):
        raise ShardError(
            f"{root / record['dir']}: shards are {masses.shape[2:]} cells, the manifest "
            f"grid is {(h, w)}"
        )
    counts = (masses.shape[0], mask.shape[0], poses.shape[0])
    if any(c != record["frames"] for c in counts) or poses.shape[1:] != (4, 4):
        raise ShardError(
            f"{root / record['dir']}: shards hold {' / '.join(map(str, counts))} "
            f"frames (masses / mask / poses), the manifest records {record['frames']}"
        )


def _size_problem(path: Path, info: Mapping[str, Any], segment: str) -> str | None:
    """What is wrong with the size of a shard file against its record, or None."""
    if not path.is_file():
        return f"{path}: missing shard file of segment {segment!r}"
    size = path.stat().st_size
    if size != info["bytes"]:
        what = "truncated" if size < info["bytes"] else "larger than recorded"
        return f"{path}: {what}: {size} bytes, the manifest records {info['bytes']}"
    return None


def _open_checked(root: Path, record: Mapping[str, Any], key: str, verify: str) -> np.ndarray:
    info = record["files"][key]
    path = root / record["dir"] / f"{key}.npy"
    problem = _size_problem(path, info, record["name"])
    if problem:
        raise ShardError(problem)
    try:
        arr = np.load(path, mmap_mode="r", allow_pickle=False)
    except Exception as exc:
        raise ShardError(f"{path}: not a readable .npy array ({exc})") from None
    if list(arr.shape) != list(info["shape"]) or str(arr.dtype) != info["dtype"]:
        raise ShardError(
            f"{path}: holds {arr.dtype} {list(arr.shape)}, the manifest records "
            f"{info['dtype']} {info['shape']}"
        )
    if verify == "checksum":
        crc = _file_crc32(path)
        if crc != info["crc32"]:
            raise ShardError(
                f"{path}: corrupted: CRC-32 {crc:08x} differs from the recorded {info['crc32']:08x}"
            )
    check_values(key, arr, str(path))
    return arr


def check_sizes(root: str | Path, manifest: Mapping[str, Any]) -> None:
    """Before training: every shard file the manifest lists exists and has the size it records
    (a ``stat`` per file, no data read), so that a truncated or missing shard is reported before
    the first step rather than in the middle of an epoch.

    Raises:
        ShardError: naming the first bad file, how many are bad, and the command that checks
            the whole dataset.
    """
    root = Path(root)
    bad = []
    for name, record in manifest["segments"].items():
        for key in ARRAYS:
            problem = _size_problem(root / record["dir"] / f"{key}.npy", record["files"][key], name)
            if problem:
                bad.append(problem)
    if bad:
        more = f" (and {len(bad) - 1} more files)" if len(bad) > 1 else ""
        raise ShardError(
            f"{bad[0]}{more}; nothing was trained. Check every shard with: "
            f"python -m dpocc.shards verify {root}"
        )


def check_values(key: str, array: np.ndarray, where: str) -> None:
    """Check the values of one shard array; a cheap vectorized pass when they are valid.

    Args:
        key: ``"masses"`` (finite, ``m(O) >= 0``, ``m(F) >= 0``, ``m(O) + m(F) <= 1``, each within
            :data:`MASS_TOLERANCE`), ``"mask"`` (0 or 1) or ``"poses"`` (finite).
        array: the ``(F, ...)`` array (a memory map is read once, in chunks of frames).
        where: what to name in the error (the file, or the segment being written).

    Raises:
        ShardError: ``"<where>: frame <t>: ..."`` with the first bad frame and cell, its values,
            and how many frames are bad.
    """
    if key == "masses":
        _check_masses(array, where)
    elif key == "mask":
        if array.size and int(array.max()) > 1:
            per_frame = array.reshape(len(array), -1).max(axis=1)
            bad = np.flatnonzero(per_frame > 1)
            t = int(bad[0])
            r, c = np.unravel_index(int(np.argmax(array[t])), array.shape[1:])
            raise ShardError(
                f"{where}: frame {t}: dynamic mask value {int(array[t, r, c])} at row {r}, col "
                f"{c} (a mask holds 0 or 1); {len(bad)} of {len(array)} frames hold such values; "
                f"the data is at fault: regenerate the segment"
            )
    elif key == "poses":
        finite = np.isfinite(array).reshape(len(array), -1).all(axis=1)
        if not finite.all():
            bad = np.flatnonzero(~finite)
            raise ShardError(
                f"{where}: frame {int(bad[0])}: the ego pose is not finite; {len(bad)} of "
                f"{len(array)} frames have such poses; the data is at fault: regenerate the segment"
            )


def _invalid_masses(masses: np.ndarray) -> np.ndarray:
    """``(F, H, W)`` True where the ``(F, 2, H, W)`` masses are not valid (NaN included)."""
    m = np.asarray(masses, dtype=np.float32)
    o, f = m[:, 0], m[:, 1]
    tol = np.float32(MASS_TOLERANCE)
    return ~((o >= -tol) & (f >= -tol) & (o + f <= 1 + tol))


def _check_masses(masses: np.ndarray, where: str) -> None:
    """:func:`check_values` of ``(F, 2, H, W)`` masses: a fast pass in the stored float16 with
    torch (imported here, not with the module: the writer and the manifest do without it), exact
    float32 only for a chunk that fails it."""
    import torch

    frames = len(masses)
    step = max(1, _CHECK_CHUNK // max(1, int(np.prod(masses.shape[1:]))))
    tol = MASS_TOLERANCE
    with warnings.catch_warnings():  # read only: torch warns that a memory map is not writable
        warnings.simplefilter("ignore", UserWarning)
        whole = torch.from_numpy(masses) if masses.dtype == np.float16 else None
    first: tuple[int, int, int, float, float] | None = None
    bad_frames = bad_cells = 0
    for s in range(0, frames, step):
        chunk = whole[s : s + step] if whole is not None else torch.from_numpy(masses[s : s + step])
        # Fast path, in the stored float16: every m(O) + m(F) rounds to <= 1 (so is <= 1 + 2^-11)
        # and every mass is >= -tol. NaN propagates through max and min and fails both.
        if bool((chunk[:, 0] + chunk[:, 1]).max() <= 1.0) and bool(chunk.min() >= -tol):
            continue
        bad = _invalid_masses(chunk.numpy())  # exact, in float32
        per_frame = bad.reshape(len(bad), -1).sum(axis=1)
        if not per_frame.any():
            continue
        bad_frames += int((per_frame > 0).sum())
        bad_cells += int(per_frame.sum())
        if first is None:
            t = int(np.flatnonzero(per_frame)[0])
            r, c = np.unravel_index(int(np.argmax(bad[t])), bad.shape[1:])
            o, f = (float(v) for v in chunk[t, :, r, c])
            first = (s + t, int(r), int(c), o, f)
    if first is not None:
        t, r, c, o, f = first
        raise ShardError(
            f"{where}: frame {t}: invalid masses at row {r}, col {c}: m(O)={o:.6g}, m(F)={f:.6g} "
            f"(valid masses are finite, m(O) >= 0, m(F) >= 0 and m(O) + m(F) <= 1); "
            f"{bad_cells} invalid cells in {bad_frames} of {frames} frames; the data is at fault: "
            f"regenerate the segment"
        )
