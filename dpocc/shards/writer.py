"""Writing a dataset's segments: atomic renames, temporary names, and removing stale temporaries.

A segment directory is written under a temporary name and renamed into place when complete, and
the manifest is replaced atomically at the end of a run (:func:`_write_json_atomic`, used by
:func:`dpocc.shards.manifest.write_manifest`): an interrupted run never leaves a half-written
shard under a final name, and a re-run resumes by skipping the segments already done. Temporary
names carry the writer's process id and machine (``.tmp-<pid>@<host>-...``): a run removes those
of its machine's dead processes, and those of another machine (jobs sharing the directory,
``dpocc.generate shard=i/n``) only once they are :data:`FOREIGN_STALE_S` old.

A full or read-only disk (:data:`dpocc.atomic.STORAGE_ERRNOS`) while writing a segment raises a
:class:`dpocc.atomic.StorageError` naming the file that failed (under the segment's final name),
after the segment's temporary directory is removed: the segment is then absent, as if never
started, and the manifest's temporary file is removed likewise.

Importing this module does not import torch.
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
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from dpocc.atomic import storage_error, storage_reason
from dpocc.shards.format import (
    FORMAT_VERSION,
    SEGMENT_RECORD,
    SEGMENTS_DIR,
    ShardError,
    _file_crc32,
    check_values,
    segment_dir_name,
)

__all__ = ["FOREIGN_STALE_S", "remove_stale_temporaries", "write_segment"]

_TMP_PREFIX = ".tmp-"
_OLD_PREFIX = ".old-"
_TMP_RE = re.compile(r"\.(?:tmp|old)-(\d+)(?:@([0-9a-f]{8}))?-")
FOREIGN_STALE_S = 3600.0
"""Age (seconds since its last change) after which a temporary of another machine's writer is
removed: its process cannot be checked from here, and a segment's files take seconds to write."""


def _host_tag() -> str:
    """8 hex digits naming this machine in temporary names."""
    return hashlib.sha256(socket.gethostname().encode()).hexdigest()[:8]


def _temporary_name(prefix: str, name: str) -> str:
    return f"{prefix}{os.getpid()}@{_host_tag()}-{uuid.uuid4().hex[:8]}-{name}"


def _write_json_atomic(path: Path, obj: Any) -> None:
    """Write ``obj`` as JSON to ``path`` through a temporary file, removed if anything fails."""
    tmp = path.with_name(_temporary_name(_TMP_PREFIX, path.name))
    try:
        with open(tmp, "w") as f:
            json.dump(obj, f, sort_keys=True, indent=1, allow_nan=False)
            f.write("\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def _write_npy(path: Path, array: np.ndarray) -> dict[str, Any]:
    """Write ``array`` as ``.npy`` (the bytes of :func:`numpy.save`) and describe the file.

    The data go through the file's own ``write``, not :meth:`numpy.ndarray.tofile`, whose
    failure on a full disk carries no errno ("N requested and M written").
    """
    array = np.ascontiguousarray(array)
    with open(path, "wb") as f:
        header = np.lib.format.header_data_from_array_1_0(array)
        np.lib.format.write_array_header_1_0(f, header)
        f.write(array.reshape(-1).view(np.uint8).data)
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
    dirname = segment_dir_name(name)
    final = seg_root / dirname
    tmp = seg_root / _temporary_name(_TMP_PREFIX, dirname)
    try:
        seg_root.mkdir(parents=True, exist_ok=True)
        tmp.mkdir()
    except OSError as exc:
        if storage_reason(exc) is None:
            raise
        raise storage_error(exc, seg_root, f"no part of segment {name!r} is written") from exc
    writing = final
    try:
        files = {}
        for key, array in (("masses", masses), ("mask", mask), ("poses", poses)):
            writing = final / f"{key}.npy"
            files[key] = _write_npy(tmp / writing.name, array)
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
        writing = final / SEGMENT_RECORD
        _write_json_atomic(tmp / SEGMENT_RECORD, record)
        writing = final
        if final.exists():
            old = seg_root / _temporary_name(_OLD_PREFIX, dirname)
            os.rename(final, old)
            os.rename(tmp, final)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.rename(tmp, final)
    except BaseException as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        if storage_reason(exc) is None:
            raise
        left = f"its temporary {tmp} is left" if tmp.exists() else "its temporary files removed"
        raise storage_error(exc, writing, f"no part of segment {name!r} is kept ({left})") from exc
    return record
