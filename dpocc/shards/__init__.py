"""The on-disk eOGM dataset: per-segment shards, a manifest, and a memory-mapped reader.

Modules, each importing only those above it (none but :mod:`~dpocc.shards.dataset` imports torch
when imported):

- :mod:`dpocc.shards.format`: the directory layout and its constants (:data:`FORMAT_VERSION`,
  :data:`MANIFEST_NAME`, ...), :class:`ShardError`, segment directory names, the value check
  (:func:`check_values`) and the check of a segment's files against its record
  (:func:`check_segment`, :func:`read_segment_record`);
- :mod:`dpocc.shards.writer`: :func:`write_segment`, atomic writes, temporary names and
  :func:`remove_stale_temporaries`;
- :mod:`dpocc.shards.splits`: the split by segment and the window policy (:func:`assign_splits`,
  :func:`train_windows`, :func:`eval_windows`, :func:`empty_splits`);
- :mod:`dpocc.shards.manifest`: :func:`build_manifest`, :func:`write_manifest`,
  :func:`load_manifest` (validation), :func:`config_hash`, :func:`settings_diff`;
- :mod:`dpocc.shards.verify`: :func:`verify_segments`, :func:`verify_dataset` and the command
  line ``python -m dpocc.shards verify DATASET`` (or ``dpocc-verify DATASET``);
- :mod:`dpocc.shards.dataset`: :class:`ShardDataset`, the torch Dataset of a split's windows.

This package re-exports their public names; :class:`ShardDataset` is imported on first use, so
that ``import dpocc.shards`` (the writer, the manifest) does not import torch.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from dpocc.shards.format import (
    FORMAT,
    FORMAT_VERSION,
    MANIFEST_NAME,
    MASS_TOLERANCE,
    SEGMENT_RECORD,
    SEGMENTS_DIR,
    SPLITS,
    ShardError,
    check_segment,
    check_sizes,
    check_values,
    read_segment_record,
    segment_dir_name,
)
from dpocc.shards.manifest import (
    build_manifest,
    config_hash,
    load_manifest,
    settings_diff,
    write_manifest,
)
from dpocc.shards.splits import assign_splits, empty_splits, eval_windows, train_windows
from dpocc.shards.verify import main, verify_dataset, verify_main, verify_segments
from dpocc.shards.writer import FOREIGN_STALE_S, remove_stale_temporaries, write_segment

if TYPE_CHECKING:
    from dpocc.shards.dataset import ShardDataset

__all__ = [
    "FOREIGN_STALE_S",
    "FORMAT",
    "FORMAT_VERSION",
    "MANIFEST_NAME",
    "MASS_TOLERANCE",
    "SEGMENTS_DIR",
    "SEGMENT_RECORD",
    "SPLITS",
    "ShardDataset",
    "ShardError",
    "assign_splits",
    "build_manifest",
    "check_segment",
    "check_sizes",
    "check_values",
    "config_hash",
    "empty_splits",
    "eval_windows",
    "load_manifest",
    "main",
    "read_segment_record",
    "remove_stale_temporaries",
    "segment_dir_name",
    "settings_diff",
    "train_windows",
    "verify_dataset",
    "verify_main",
    "verify_segments",
    "write_manifest",
    "write_segment",
]


def __getattr__(name: str) -> Any:
    """``ShardDataset``, imported from :mod:`dpocc.shards.dataset` (and torch) on first use."""
    if name == "ShardDataset":
        from dpocc.shards.dataset import ShardDataset

        globals()[name] = ShardDataset
        return ShardDataset
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})
