"""The torch Dataset over one split of an eOGM dataset; the only module of the package that
imports torch when it is imported.

:class:`ShardDataset` opens shards with ``np.load(mmap_mode="r")`` and checks each one (size,
array header, checksum, values: :func:`dpocc.shards.format.check_segment`) the first time it is
used; a broken shard raises :class:`~dpocc.shards.format.ShardError` naming the file (and the
frame, for a bad value), and the other segments stay readable.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from dpocc.shards.format import MANIFEST_NAME, SPLITS, ShardError, check_segment
from dpocc.shards.manifest import _flatten, load_manifest

__all__ = ["ShardDataset"]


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
