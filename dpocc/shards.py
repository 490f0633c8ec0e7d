"""The on-disk eOGM dataset: per-segment shards, a manifest, and a memory-mapped reader.

Layout of a dataset directory (written by ``python -m dpocc.generate``)::

    manifest.json                      format, settings, config hash, segments, splits, windows
    segments/<segment>/masses.npy      (F, 2, H, W) float16  m(O), m(F) per frame
    segments/<segment>/mask.npy        (F, H, W) uint8       dynamic mask (0 / 1)
    segments/<segment>/poses.npy       (F, 4, 4) float64     world_from_vehicle per frame (m)
    segments/<segment>/segment.json    frames, timestamps, per-frame mask sizes, file sizes and
                                       CRC-32 checksums, the settings hash, statistics

A segment directory is written under a temporary name and renamed into place when complete, and
the manifest is replaced atomically at the end of a run: an interrupted run never leaves a
half-written shard under a final name, and a re-run resumes by skipping the segments already
done. Temporary names carry the writer's process id and machine (``.tmp-<pid>@<host>-...``): a
run removes those of its machine's dead processes, and those of another machine (jobs sharing the
directory, ``dpocc.generate shard=i/n``) only once they are :data:`FOREIGN_STALE_S` old.

:class:`ShardDataset` opens shards with ``np.load(mmap_mode="r")`` and checks each one (size,
array header, checksum, values) the first time it is used; a broken shard raises
:class:`ShardError` naming the file (and the frame, for a bad value), and the other segments stay
readable. Valid values: finite masses with ``m(O) >= 0``, ``m(F) >= 0``, ``m(O) + m(F) <= 1``
(within :data:`MASS_TOLERANCE`), a mask of 0 and 1, finite poses.

``python -m dpocc.shards verify DATASET`` (or ``dpocc-verify DATASET``) checks every shard of a
dataset and prints what is broken.

Windows (docs/decisions.md, "Sequences and splits"): the split is by segment; a training window
lies inside a run of at least ``min_run`` consecutive frames with a non-empty dynamic mask;
validation windows overlap (``stride``); test windows do not (stride = sequence length).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
import shutil
import socket
import time
import uuid
import warnings
import zlib
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from dpocc.errors import DpoccError

__all__ = [
    "FOREIGN_STALE_S",
    "FORMAT",
    "FORMAT_VERSION",
    "MANIFEST_NAME",
    "MASS_TOLERANCE",
    "SPLITS",
    "ShardDataset",
    "ShardError",
    "assign_splits",
    "build_manifest",
    "check_segment",
    "check_values",
    "config_hash",
    "empty_splits",
    "eval_windows",
    "load_manifest",
    "main",
    "read_segment_record",
    "remove_stale_temporaries",
    "segment_dir_name",
    "train_windows",
    "verify_dataset",
    "verify_main",
    "verify_segments",
    "write_manifest",
    "write_segment",
]

FORMAT = "dpocc-eogm-shards"
FORMAT_VERSION = 2
"""Version 2 added ``poses.npy`` (the ego poses, for the ego-motion baseline)."""
MANIFEST_NAME = "manifest.json"
SEGMENTS_DIR = "segments"
SEGMENT_RECORD = "segment.json"
SPLITS = ("train", "val", "test")
ARRAYS = {"masses": "float16", "mask": "uint8", "poses": "float64"}
_TMP_PREFIX = ".tmp-"
_OLD_PREFIX = ".old-"
_TMP_RE = re.compile(r"\.(?:tmp|old)-(\d+)(?:@([0-9a-f]{8}))?-")
FOREIGN_STALE_S = 3600.0
"""Age (seconds since its last change) after which a temporary of another machine's writer is
removed: its process cannot be checked from here, and a segment's files take seconds to write."""


MASS_TOLERANCE = 2.0**-10
"""Slack of the mass bounds checked in shards: the float16 machine epsilon. Rounding valid masses
to float16 moves each by at most 2^-12 (below 1), so any valid mass stored to the nearest float16
passes; the generator's masses meet the bounds exactly (:func:`dpocc.eogm.to_float16_masses`)."""
_CHECK_CHUNK = 1 << 22  # values per chunk of the value check (8 MB of float16)


class ShardError(DpoccError, ValueError):
    """A dataset directory, manifest or shard is missing, broken or does not match."""


# --------------------------------------------------------------------------- helpers


def _canonical(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)


def config_hash(settings: Mapping[str, Any]) -> str:
    """16 hex digits of the SHA-256 of the canonical JSON of ``settings``."""
    return hashlib.sha256(_canonical(settings).encode()).hexdigest()[:16]


def _flatten(d: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(d, Mapping):
        out: dict[str, Any] = {}
        for k, v in d.items():
            out.update(_flatten(v, f"{prefix}{k}."))
        return out
    return {prefix[:-1]: d}


def settings_diff(old: Mapping[str, Any], new: Mapping[str, Any], limit: int = 6) -> str:
    """Human-readable list of the keys whose values differ between two settings trees."""
    a, b = _flatten(old), _flatten(new)
    keys = sorted(k for k in set(a) | set(b) if a.get(k, "<absent>") != b.get(k, "<absent>"))
    parts = [f"{k}: {a.get(k, '<absent>')!r} -> {b.get(k, '<absent>')!r}" for k in keys[:limit]]
    if len(keys) > limit:
        parts.append(f"... and {len(keys) - limit} more")
    return "; ".join(parts)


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


def _host_tag() -> str:
    """8 hex digits naming this machine in temporary names."""
    return hashlib.sha256(socket.gethostname().encode()).hexdigest()[:8]


def _temporary_name(prefix: str, name: str) -> str:
    return f"{prefix}{os.getpid()}@{_host_tag()}-{uuid.uuid4().hex[:8]}-{name}"


def _write_json_atomic(path: Path, obj: Any) -> None:
    tmp = path.with_name(_temporary_name(_TMP_PREFIX, path.name))
    with open(tmp, "w") as f:
        json.dump(obj, f, sort_keys=True, indent=1, allow_nan=False)
        f.write("\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _write_npy(path: Path, array: np.ndarray) -> dict[str, Any]:
    with open(path, "wb") as f:
        np.lib.format.write_array(f, np.ascontiguousarray(array), allow_pickle=False)
        f.flush()
        os.fsync(f.fileno())
    return {
        "bytes": path.stat().st_size,
        "crc32": _file_crc32(path),
        "dtype": str(array.dtype),
        "shape": list(array.shape),
    }


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_temporaries(root: str | Path) -> list[Path]:
    """Delete temporary shard directories / files left by dead writer processes.

    A temporary of this machine is removed when its process is dead (or is this one); one of
    another machine (a directory shared by jobs on several machines) when it has not changed for
    :data:`FOREIGN_STALE_S` seconds, since the process that writes it cannot be checked from here.

    Returns:
        The paths removed.
    """
    removed: list[Path] = []
    host = _host_tag()
    for folder in (Path(root), Path(root) / SEGMENTS_DIR):
        if not folder.is_dir():
            continue
        for p in folder.iterdir():
            if not p.name.startswith((_TMP_PREFIX, _OLD_PREFIX)):
                continue
            m = _TMP_RE.match(p.name)
            if m and m.group(2) is not None and m.group(2) != host:
                try:
                    age = time.time() - p.lstat().st_mtime
                except FileNotFoundError:  # renamed into place or removed meanwhile
                    continue
                if age < FOREIGN_STALE_S:
                    continue
            elif m and _pid_alive(int(m.group(1))) and int(m.group(1)) != os.getpid():
                continue
            if p.is_dir():
                shutil.rmtree(p, ignore_errors=True)
            else:
                with contextlib.suppress(FileNotFoundError):
                    p.unlink()
            removed.append(p)
    return removed


# --------------------------------------------------------------------------- writing


def write_segment(
    root: str | Path,
    name: str,
    masses: np.ndarray,
    mask: np.ndarray,
    *,
    timestamps: Sequence[int],
    poses: np.ndarray,
    segment_hash: str,
    settings: Mapping[str, Any] | None = None,
    stats: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Write one segment's shards atomically and return its record (``segment.json``).

    Args:
        root: dataset directory.
        name: segment name (as the source gives it).
        masses: ``(F, 2, H, W)`` float16 masses.
        mask: ``(F, H, W)`` uint8 dynamic masks.
        timestamps: ``F`` frame timestamps, microseconds.
        poses: ``(F, 4, 4)`` world_from_vehicle of each frame (metres), stored as float64.
        segment_hash: hash of the settings that produced the shards.
        settings: those settings (JSON-ready), kept to explain a mismatch.
        stats: JSON-ready statistics to keep with the segment.

    Returns:
        The segment record.
    """
    masses = np.asarray(masses)
    mask = np.asarray(mask)
    if masses.dtype != np.float16 or masses.ndim != 4 or masses.shape[1] != 2:
        raise ShardError(
            f"segment {name!r}: masses must be (F, 2, H, W) float16, got {masses.shape} "
            f"{masses.dtype}"
        )
    f, _, h, w = masses.shape
    if mask.dtype != np.uint8 or mask.shape != (f, h, w):
        raise ShardError(
            f"segment {name!r}: mask must be {(f, h, w)} uint8, got {mask.shape} {mask.dtype}"
        )
    if len(timestamps) != f:
        raise ShardError(f"segment {name!r}: {len(timestamps)} timestamps for {f} frames")
    poses = np.asarray(poses, dtype=np.float64)
    if poses.shape != (f, 4, 4) or not np.isfinite(poses).all():
        raise ShardError(
            f"segment {name!r}: poses must be {(f, 4, 4)} finite world_from_vehicle matrices, "
            f"got shape {poses.shape}"
        )
    check_values("masses", masses, f"segment {name!r}")
    check_values("mask", mask, f"segment {name!r}")
    seg_root = Path(root) / SEGMENTS_DIR
    seg_root.mkdir(parents=True, exist_ok=True)
    dirname = segment_dir_name(name)
    final = seg_root / dirname
    tmp = seg_root / _temporary_name(_TMP_PREFIX, dirname)
    tmp.mkdir()
    try:
        files = {
            "masses": _write_npy(tmp / "masses.npy", masses),
            "mask": _write_npy(tmp / "mask.npy", mask),
            "poses": _write_npy(tmp / "poses.npy", poses),
        }
        record = {
            "format_version": FORMAT_VERSION,
            "name": name,
            "dir": f"{SEGMENTS_DIR}/{dirname}",
            "frames": int(f),
            "grid": [int(h), int(w)],
            "timestamps": [int(t) for t in timestamps],
            "mask_cells": [int(c) for c in mask.reshape(f, -1).sum(axis=1)],
            "files": files,
            "segment_hash": segment_hash,
            "settings": dict(settings or {}),
            "stats": dict(stats or {}),
        }
        _write_json_atomic(tmp / SEGMENT_RECORD, record)
        if final.exists():
            old = seg_root / _temporary_name(_OLD_PREFIX, dirname)
            os.rename(final, old)
            os.rename(tmp, final)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.rename(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return record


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


def _open_checked(root: Path, record: Mapping[str, Any], key: str, verify: str) -> np.ndarray:
    info = record["files"][key]
    path = root / record["dir"] / f"{key}.npy"
    if not path.exists():
        raise ShardError(f"{path}: missing shard file of segment {record['name']!r}")
    size = path.stat().st_size
    if size != info["bytes"]:
        what = "truncated" if size < info["bytes"] else "larger than recorded"
        raise ShardError(f"{path}: {what}: {size} bytes, the manifest records {info['bytes']}")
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


# --------------------------------------------------------------------------- splits & windows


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


def build_manifest(
    records: Sequence[Mapping[str, Any]],
    *,
    settings: Mapping[str, Any],
    segment_hash: str,
    grid: Mapping[str, Any],
    dataset: Mapping[str, Any],
) -> dict[str, Any]:
    """The manifest of a dataset from its segment records (in source order).

    Args:
        records: one ``segment.json`` record per segment.
        settings: every setting that shaped the dataset (hashed into ``config_hash``).
        segment_hash: hash of the settings that shape the shards.
        grid: ``{"height", "width", "resolution"}``.
        dataset: ``sequence_length``, ``split`` (``seed``, ``fractions``), ``train``
            (``stride``, ``min_run``), ``val`` (``stride``), ``test`` (``stride``); strides and
            ``min_run`` may be None (defaults: train 1, val 1, test = sequence length, min_run =
            sequence length).
    """
    length = int(dataset["sequence_length"])
    if length < 1:
        raise ShardError(f"dataset.sequence_length must be >= 1, got {length}")
    names = [r["name"] for r in records]
    if len(set(names)) != len(names):
        raise ShardError("the source gave the same segment name twice")
    split_cfg = dataset.get("split", {})
    assignment = assign_splits(names, split_cfg.get("fractions", {}), split_cfg.get("seed", 0))

    def opt(section: str, key: str, default: int) -> int:
        value = (dataset.get(section) or {}).get(key)
        value = default if value is None else value
        if not isinstance(value, int) or isinstance(value, bool) or value < 1:
            raise ShardError(f"dataset.{section}.{key} must be a positive integer, got {value!r}")
        return value

    train_stride = opt("train", "stride", 1)
    min_run = opt("train", "min_run", length)
    val_stride = opt("val", "stride", 1)
    test_stride = opt("test", "stride", length)
    by_name = {r["name"]: r for r in records}
    splits: dict[str, Any] = {}
    for split in SPLITS:
        windows: list[list[Any]] = []
        for name in assignment[split]:
            rec = by_name[name]
            if split == "train":
                starts = train_windows(rec["mask_cells"], length, train_stride, min_run)
            else:
                stride = val_stride if split == "val" else test_stride
                starts = eval_windows(rec["frames"], length, stride)
            windows.extend([name, s] for s in starts)
        splits[split] = {"segments": assignment[split], "windows": windows}
    segments = {
        r["name"]: {k: r[k] for k in ("dir", "frames", "files", "mask_cells", "stats")}
        for r in records
    }
    totals = _total_stats([r.get("stats", {}) for r in records])
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "config_hash": config_hash(settings),
        "segment_hash": segment_hash,
        "settings": dict(settings),
        "grid": {
            "height": int(grid["height"]),
            "width": int(grid["width"]),
            "resolution": float(grid["resolution"]),
        },
        "sequence_length": length,
        "arrays": {
            "masses": {
                "dtype": "float16",
                "shape": ["frames", 2, "height", "width"],
                "channels": ["m(O)", "m(F)"],
            },
            "mask": {"dtype": "uint8", "shape": ["frames", "height", "width"]},
            "poses": {
                "dtype": "float64",
                "shape": ["frames", 4, 4],
                "meaning": "world_from_vehicle, metres",
            },
        },
        "segment_order": names,
        "segments": segments,
        "splits": splits,
        "counts": {s: len(splits[s]["windows"]) for s in SPLITS},
        "stats": totals,
    }


def _total_stats(stats: Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    total: dict[str, Any] = {}
    for st in stats:
        for k, v in st.items():
            if isinstance(v, Mapping):
                sub = total.setdefault(k, {})
                for kk, vv in v.items():
                    sub[kk] = sub.get(kk, 0) + vv
            elif isinstance(v, int | float) and not isinstance(v, bool):
                total[k] = total.get(k, 0) + v
    return total


def write_manifest(root: str | Path, manifest: Mapping[str, Any]) -> Path:
    """Write ``manifest.json`` atomically; returns its path."""
    path = Path(root) / MANIFEST_NAME
    _write_json_atomic(path, manifest)
    return path


# --------------------------------------------------------------------------- reading

_REQUIRED = {
    "format": str,
    "format_version": int,
    "config_hash": str,
    "grid": dict,
    "sequence_length": int,
    "segments": dict,
    "splits": dict,
    "counts": dict,
}


def load_manifest(root: str | Path) -> dict[str, Any]:
    """Read and validate a dataset's manifest.

    Returns:
        The manifest dict. Keys: ``grid`` (``height``, ``width``, ``resolution`` metres),
        ``sequence_length``, ``counts`` (windows per split), ``splits`` (per split:
        ``segments``, ``windows`` as ``[segment, start]``), ``segments`` (per segment: ``dir``,
        ``frames``, ``files``, ``mask_cells``, ``stats``), ``settings``, ``config_hash``,
        ``segment_hash``, ``stats``, ``format``, ``format_version``.

    Raises:
        ShardError: naming the directory or the manifest file and what is wrong.
    """
    root = Path(root)
    if not root.is_dir():
        raise ShardError(f"{root}: no such dataset directory")
    path = root / MANIFEST_NAME
    if not path.exists():
        raise ShardError(
            f"{root}: no {MANIFEST_NAME} in this directory (not a dataset written by "
            f"dpocc.generate, or its generation has not finished)"
        )
    try:
        man = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ShardError(f"{path}: unreadable manifest ({exc})") from None
    if not isinstance(man, dict):
        raise ShardError(f"{path}: the manifest must be a JSON object")
    for key, kind in _REQUIRED.items():
        if key not in man:
            raise ShardError(f"{path}: missing key {key!r}")
        if not isinstance(man[key], kind) or isinstance(man[key], bool):
            raise ShardError(f"{path}: {key!r} must be a {kind.__name__}, got {man[key]!r}")
    if man["format"] != FORMAT:
        raise ShardError(f"{path}: format {man['format']!r} is not {FORMAT!r}")
    if man["format_version"] != FORMAT_VERSION:
        raise ShardError(
            f"{path}: format_version {man['format_version']} is not supported (this dpocc reads "
            f"version {FORMAT_VERSION}, which stores the ego poses); regenerate the dataset with "
            f"`python -m dpocc.generate out_dir={root} overwrite=true` and the overrides it was "
            f"made with"
        )
    for key in ("height", "width", "resolution"):
        if key not in man["grid"]:
            raise ShardError(f"{path}: grid has no {key!r}")
    if not man["segments"]:
        raise ShardError(f"{root}: the manifest lists no segments (no shards in this dataset)")
    length = man["sequence_length"]
    for split in SPLITS:
        if split not in man["splits"]:
            raise ShardError(f"{path}: splits has no {split!r}")
        for k, (seg, start) in enumerate(man["splits"][split]["windows"]):
            rec = man["segments"].get(seg)
            if rec is None:
                raise ShardError(f"{path}: {split} window {k} refers to unknown segment {seg!r}")
            if not 0 <= start <= rec["frames"] - length:
                raise ShardError(
                    f"{path}: {split} window {k} ({seg!r}, start {start}) does not fit in the "
                    f"segment's {rec['frames']} frames"
                )
    return man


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


class ShardDataset(Dataset):
    """Windows of one split of an eOGM dataset, read memory-mapped.

    Args:
        root: dataset directory (with ``manifest.json``).
        split: ``"train"``, ``"val"`` or ``"test"``.
        verify: check applied the first time each segment is opened in a process:
            ``"checksum"`` (size, header, CRC-32; default) or ``"size"`` (size and header).
        skip_invalid: check every segment of the split now and leave out the windows of broken
            ones (default: a broken segment raises :class:`ShardError` when one of its windows
            is read).
        expect: optional ``{dotted manifest key: value}`` the manifest must match, e.g.
            ``{"sequence_length": 20, "grid.height": 128}``.

    Items are dicts: ``masses`` float32 ``(T, 2, H, W)``, ``mask`` float32 ``(T, H, W)``,
    ``poses`` float64 ``(T, 4, 4)`` (world_from_vehicle, metres), ``segment`` str, ``start``
    int (first frame of the window in its segment).
    """

    def __init__(
        self,
        root: str | Path,
        split: str = "train",
        *,
        verify: str = "checksum",
        skip_invalid: bool = False,
        expect: Mapping[str, Any] | None = None,
    ) -> None:
        if split not in SPLITS:
            raise ShardError(f"split must be one of {list(SPLITS)}, got {split!r}")
        if verify not in ("checksum", "size"):
            raise ShardError(f"verify must be 'checksum' or 'size', got {verify!r}")
        self.root = Path(root)
        self.split = split
        self.verify = verify
        self.manifest = load_manifest(self.root)
        man = self.manifest
        flat = _flatten(man)
        for key, value in dict(expect or {}).items():
            have = flat.get(key, "<absent>")
            if have != value:
                raise ShardError(
                    f"{self.root / MANIFEST_NAME}: {key} is {have!r}, expected {value!r}"
                )
        self.sequence_length = int(man["sequence_length"])
        self.grid = (int(man["grid"]["height"]), int(man["grid"]["width"]))
        self.segments = {n: {"name": n, **rec} for n, rec in man["segments"].items()}
        windows = [(str(s), int(t)) for s, t in man["splits"][split]["windows"]]
        self.invalid: dict[str, str] = {}
        self._cache: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        if skip_invalid:
            for name in dict.fromkeys(s for s, _ in windows):
                try:
                    self._open(name)
                except ShardError as exc:
                    self.invalid[name] = str(exc)
            windows = [w for w in windows if w[0] not in self.invalid]
        self.windows = windows

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_cache"] = {}
        return state

    def _open(self, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        cache = self._cache
        if name not in cache:
            cache[name] = check_segment(self.root, self.segments[name], self.verify, self.grid)
        return cache[name]

    def __len__(self) -> int:
        return len(self.windows)

    def __getitem__(self, index: int) -> dict[str, Any]:
        n = len(self.windows)
        if not -n <= index < n:
            raise IndexError(f"window {index} is outside the {self.split} split ({n} windows)")
        name, start = self.windows[index]
        masses, mask, poses = self._open(name)
        stop = start + self.sequence_length
        return {
            "masses": torch.from_numpy(np.asarray(masses[start:stop], dtype=np.float32)),
            "mask": torch.from_numpy(np.asarray(mask[start:stop], dtype=np.float32)),
            "poses": torch.from_numpy(np.array(poses[start:stop], dtype=np.float64)),
            "segment": name,
            "start": start,
        }

    @property
    def frame_count(self) -> int:
        """Total frames of the split's segments."""
        names = self.manifest["splits"][self.split]["segments"]
        return int(sum(self.segments[n]["frames"] for n in names))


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


if __name__ == "__main__":
    raise SystemExit(main())
