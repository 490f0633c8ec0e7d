"""A dataset's ``manifest.json``: built from the segment records, written atomically, validated.

:func:`build_manifest` applies the split and window policy (:mod:`dpocc.shards.splits`) to the
segment records; :func:`config_hash` is the hash of the settings kept with it, and
:func:`settings_diff` says which settings differ. :func:`load_manifest` reads and validates a
manifest, naming the file and what is wrong in a :class:`~dpocc.shards.format.ShardError`.

Importing this module does not import torch.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from dpocc.atomic import storage_error, storage_reason
from dpocc.shards.format import (
    FORMAT,
    FORMAT_VERSION,
    MANIFEST_NAME,
    SPLITS,
    ShardError,
)
from dpocc.shards.splits import assign_splits, eval_windows, train_windows
from dpocc.shards.writer import _write_json_atomic

__all__ = [
    "build_manifest",
    "config_hash",
    "load_manifest",
    "settings_diff",
    "write_manifest",
]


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


# --------------------------------------------------------------------------- writing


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
    """Write ``manifest.json`` atomically; returns its path.

    Raises:
        dpocc.atomic.StorageError: the disk is full or the directory read-only; the temporary
            file is removed and an earlier manifest, if any, is unchanged.
    """
    path = Path(root) / MANIFEST_NAME
    try:
        _write_json_atomic(path, manifest)
    except OSError as exc:
        if storage_reason(exc) is None:
            raise
        kept = "the earlier one is kept unchanged" if path.exists() else "none is written"
        raise storage_error(exc, path, f"{kept}, no temporary file is left") from exc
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
