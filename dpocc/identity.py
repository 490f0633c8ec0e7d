"""Which dataset a result was scored on, and the refusals that keep results of different datasets
apart (docs/decisions.md, "Dataset of a result").

Every result that ``python -m dpocc.evaluate`` or ``python -m dpocc.train`` writes
(``<split>_metrics.json``, ``metrics.json`` and the meta of ``<split>_windows.npz``) carries a
``dataset`` entry, :func:`dataset_identity`: the dataset's root (absolute), its manifest's
``config_hash`` (the hash of every setting that shaped it) and its grid (height, width, cell
size in metres). Two identities name the same dataset when their ``config_hash`` and grid agree
(:func:`same_dataset`), wherever the dataset lies: a copied or moved dataset is the same one.

:func:`refuse_other_dataset` keeps an evaluation from replacing a result of another dataset;
:func:`check_one_dataset` keeps a table from holding rows of different datasets or windows.
Results written before identities were recorded have none: they are accepted, their dataset
unknown (a warning says which).

Importing this module does not import torch.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from dpocc.errors import ConfigError
from dpocc.shards.manifest import load_manifest

__all__ = [
    "check_one_dataset",
    "dataset_identity",
    "describe",
    "identity_of",
    "refuse_other_dataset",
    "same_dataset",
]


def dataset_identity(root: str | Path, manifest: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """``{"root", "config_hash", "grid": {"height", "width", "resolution"}}`` of the dataset at
    ``root`` (its ``manifest.json`` read and validated unless ``manifest`` is given); ``root``
    is made absolute.

    Raises:
        ShardError: ``root`` holds no valid dataset.
    """
    man = load_manifest(root) if manifest is None else manifest
    grid = man["grid"]
    return {
        "root": str(Path(root).absolute()),
        "config_hash": str(man["config_hash"]),
        "grid": {
            "height": int(grid["height"]),
            "width": int(grid["width"]),
            "resolution": float(grid["resolution"]),
        },
    }


def identity_of(result: Mapping[str, Any] | None) -> dict[str, Any] | None:
    """The ``dataset`` a result records, or None (a result written before dpocc recorded it)."""
    found = (result or {}).get("dataset")
    return dict(found) if isinstance(found, Mapping) and found.get("config_hash") else None


def same_dataset(a: Mapping[str, Any], b: Mapping[str, Any]) -> bool:
    """Whether two identities name one dataset: the same ``config_hash`` and grid (the root may
    differ)."""
    return a.get("config_hash") == b.get("config_hash") and dict(a.get("grid") or {}) == dict(
        b.get("grid") or {}
    )


def describe(identity: Mapping[str, Any] | None) -> str:
    """``<root> (config_hash <hash>, <H>x<W> cells of <resolution> m)``, for messages."""
    if identity is None:
        return "an unrecorded dataset"
    g = identity.get("grid") or {}
    return (
        f"{identity.get('root')} (config_hash {identity.get('config_hash')}, "
        f"{g.get('height')}x{g.get('width')} cells of {g.get('resolution')} m)"
    )


def refuse_other_dataset(path: str | Path, identity: Mapping[str, Any]) -> None:
    """Refuse to replace the result file ``path`` when it records another dataset than
    ``identity``. A missing file, an unreadable one or one without an identity (written before
    dpocc recorded it) may be replaced.

    Raises:
        ConfigError: one line naming both datasets and ``--out``.
    """
    path = Path(path)
    try:
        old = identity_of(json.loads(path.read_text()))
    except (OSError, ValueError):
        return
    if old is not None and not same_dataset(old, identity):
        raise ConfigError(
            f"{path} holds results on another dataset, {describe(old)}; this evaluation is on "
            f"{describe(identity)}; pass --out <another dir> to keep both"
        )


def check_one_dataset(
    rows: Sequence[Mapping[str, Any]], prog: str = "dpocc.report", *, warn: bool = True
) -> None:
    """Refuse a table whose rows were scored on different datasets or windows.

    Args:
        rows: each with ``label``, ``dataset`` (an identity or None) and ``windows`` (a
            :class:`dpocc.paired.WindowValues` or None).
        prog: the command, for the warning.
        warn: whether to print the warning.

    Rows with an identity must all name one dataset (:func:`same_dataset`); rows with per-window
    values must all hold the same set of windows (their order may differ). Rows without an
    identity are not refused: one warning line on stderr names them (when ``warn``).

    Raises:
        ConfigError: one line naming the two rows and their datasets.
    """
    known = [r for r in rows if r.get("dataset") is not None]
    if known:
        first = known[0]
        for r in known[1:]:
            if not same_dataset(first["dataset"], r["dataset"]):
                raise ConfigError(
                    f"{first['label']} and {r['label']} were scored on different datasets: "
                    f"{first['label']} on {describe(first['dataset'])}, {r['label']} on "
                    f"{describe(r['dataset'])}; report each dataset's results in a table of "
                    "its own"
                )
    scored = [r for r in rows if r.get("windows") is not None]
    if scored:
        first = scored[0]
        ids = set(first["windows"].identities())
        for r in scored[1:]:
            theirs = set(r["windows"].identities())
            if theirs != ids:
                (seg, start), *_ = sorted(ids ^ theirs)
                raise ConfigError(
                    f"{first['label']} and {r['label']} were scored on different windows "
                    f"({len(ids)} and {len(theirs)}; {seg} from frame {start} is in one only): "
                    f"{first['label']} on {describe(first.get('dataset'))}, {r['label']} on "
                    f"{describe(r.get('dataset'))}; score both on the same dataset and split"
                )
    unknown = [str(r["label"]) for r in rows if r.get("dataset") is None]
    if unknown and warn:
        print(
            f"{prog}: warning: {', '.join(unknown)}: the dataset of these results is unknown "
            "(written before dpocc recorded it) and was not checked; evaluate them again to "
            "record it",
            file=sys.stderr,
            flush=True,
        )
