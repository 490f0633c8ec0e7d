"""Short labels of training runs for tables and figures, from what was typed to make them.

A run started by ``python -m dpocc.train`` (alone, in a ``-m`` sweep or by the pipeline) keeps
its command-line overrides in ``<run>/overrides.yaml``. Its label is the network's name,
the overrides that tell it apart from the other runs shown beside it, with short keys
(``alpha=10`` for ``loss.alpha=10``, ``size=tiny``), and its training stage::

    Double-prong, alpha=10, stage 2
    PredNet, size=tiny, stage 1

- ``model=...`` is the network's name; ``stage=...`` (read from the run's ``config.yaml``) is
  ``stage 1`` (one_step) or ``stage 2`` (recursive).
- Overrides that say where a run writes, how it resumes or how it executes (``data.root``,
  ``hydra.*``, ``init_from``, ``ckpt_path``, ``threads``, ``model.checkpoint``, ...; see
  :data:`BOOKKEEPING`) never appear.
- An override shared by all the runs shown (``experiment=demo`` in every run of ``make demo``)
  does not appear either: it tells nothing apart. A ``model.*`` key belongs to its network, so it
  is compared among the runs of the same network only.
- A short key used by two different keys (``model.kernel_size``, ``x.kernel_size``) stays whole.
- Runs still alike get their directory's name added, so that labels never repeat.

:func:`wrap_label` breaks a label into lines of a given width for figures.
"""

from __future__ import annotations

import json
import textwrap
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from omegaconf import OmegaConf

from dpocc.rundir import CONFIG, METRICS, OVERRIDES

__all__ = [
    "BOOKKEEPING",
    "STAGE_NAMES",
    "RunDescription",
    "describe_run",
    "override_values",
    "read_overrides",
    "run_labels",
    "run_stage",
    "stage_label",
    "varying_keys",
    "wrap_label",
]

STAGE_NAMES = {"one_step": "stage 1", "recursive": "stage 2"}
# Keys that never name what a run learned, with every key under them.
BOOKKEEPING = (
    "hydra",
    "data.root",
    "data.num_workers",
    "data.pin_memory",
    "run_dir",
    "init_from",
    "stages",
    "ckpt_path",
    "test_after_fit",
    "threads",
    "figure_every_n_epochs",
    "callbacks",
    "logger",
    "model.channels_last",
    "model.checkpoint",
    "model.return_errors",
)
_DELETED = "\0deleted"  # the value of a ``~key`` override
_ABSENT = "\0absent"


@dataclass(frozen=True)
class RunDescription:
    """What a label is made of.

    Attributes:
        name: the network's display name.
        stage: the training stage (``one_step``, ``recursive``) or None when unknown.
        overrides: key -> value as typed, in the typed order, bookkeeping left out; ``model``
            and ``stage`` left out too (they are ``name`` and ``stage``).
        run_dir: the run directory.
    """

    name: str
    stage: str | None = None
    overrides: dict[str, str] = field(default_factory=dict)
    run_dir: str = ""


def read_overrides(run_dir: str | Path) -> list[str]:
    """The overrides a run was started with: its ``overrides.yaml`` (written by ``dpocc.train``),
    else Hydra's ``.hydra/overrides.yaml`` (other Hydra apps); [] without either."""
    for path in (Path(run_dir) / OVERRIDES, Path(run_dir) / ".hydra" / "overrides.yaml"):
        if path.is_file():
            return [str(o) for o in OmegaConf.load(path)]
    return []


def _parse(overrides: Sequence[str]) -> dict[str, str]:
    from hydra.core.override_parser.overrides_parser import OverridesParser

    parsed = {}
    for override in OverridesParser.create().parse_overrides(list(overrides)):
        key = override.key_or_group
        if override.package:
            key = f"{key}@{override.package}"
        if key in ("model", "stage") or _is_bookkeeping(key):
            continue
        if override.is_delete():
            parsed[key] = _DELETED
        else:
            parsed[key] = override.get_value_element_as_str()
    return parsed


def override_values(overrides: Sequence[str]) -> dict[str, str]:
    """key -> value as typed of the overrides that say what a run learned: bookkeeping
    (:data:`BOOKKEEPING`), ``model`` and ``stage`` left out; ``~key`` gives a marker value."""
    return _parse(overrides)


def _is_bookkeeping(key: str) -> bool:
    """``key`` is bookkeeping or lies under it (``callbacks.progress``, ``hydra.run.dir``)."""
    return any(key == e.rstrip(".") or key.startswith(e.rstrip(".") + ".") for e in BOOKKEEPING)


def run_stage(run_dir: str | Path) -> str | None:
    """The training stage of a run (``one_step``, ``recursive``): its ``config.yaml``, else its
    ``metrics.json``; None without either."""
    run_dir = Path(run_dir)
    config = run_dir / CONFIG
    if config.is_file():
        stage = OmegaConf.load(config).get("stage")
        if stage is not None and stage.get("name"):
            return str(stage.name)
    metrics = run_dir / METRICS
    if metrics.is_file():
        return json.loads(metrics.read_text()).get("stage")
    return None


def describe_run(run_dir: str | Path, name: str) -> RunDescription:
    """The label's parts of the run in ``run_dir`` whose network is called ``name``."""
    run_dir = Path(run_dir)
    return RunDescription(
        name=name,
        stage=run_stage(run_dir),
        overrides=_parse(read_overrides(run_dir)),
        run_dir=str(run_dir),
    )


def stage_label(stage: str | None) -> str:
    """``stage 1`` / ``stage 2`` for the paper's stages, ``stage=<name>`` for others."""
    if not stage:
        return ""
    return STAGE_NAMES.get(stage, f"stage={stage}")


def varying_keys(runs: Sequence[RunDescription]) -> list[str]:
    """The override keys whose values (or presence) differ among ``runs``."""
    varying = []
    for key in dict.fromkeys(k for r in runs for k in r.overrides):
        if key.startswith("model."):  # a network's own setting: compared within the network
            names = {r.name for r in runs if key in r.overrides}
            differs = any(
                len({r.overrides.get(key, _ABSENT) for r in runs if r.name == n}) > 1 for n in names
            )
        else:
            differs = len({r.overrides.get(key, _ABSENT) for r in runs}) > 1
        if differs:
            varying.append(key)
    return varying


def _short_keys(keys: Sequence[str]) -> dict[str, str]:
    short = {k: k.split("@")[0].split(".")[-1] for k in keys}
    counts: dict[str, int] = {}
    for s in short.values():
        counts[s] = counts.get(s, 0) + 1
    return {k: (s if counts[s] == 1 else k) for k, s in short.items()}


def _display(value: str) -> str:
    """A value as a label shows it: a number with more than 4 significant digits (an Optuna
    trial's ``23.742999307421833``) as 4 (``23.74``); anything else as typed."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        return value
    short = f"{number:.4g}"
    return short if len(short) < len(str(value)) and "e" not in short else value


def run_labels(runs: Sequence[RunDescription]) -> list[str]:
    """One label per run, in order, never two alike (module docstring)."""
    varying = varying_keys(runs)
    short = _short_keys(varying)
    labels = []
    for run in runs:
        parts = [run.name]
        for key in run.overrides:
            if key in short:
                value = run.overrides[key]
                shown = _display(value)
                parts.append(f"~{short[key]}" if value == _DELETED else f"{short[key]}={shown}")
        if run.stage:
            parts.append(stage_label(run.stage))
        labels.append(", ".join(parts))
    for label, n in Counter(labels).items():
        if n == 1:
            continue
        alike = [i for i, other in enumerate(labels) if other == label]
        named = [f"{label} ({Path(runs[i].run_dir).name})" for i in alike]
        if len(set(named)) < n:  # the same directory names too
            named = [f"{label} (#{k + 1})" for k in range(n)]
        for i, new in zip(alike, named, strict=True):
            labels[i] = new
    return labels


def wrap_label(label: str, width: int) -> str:
    """``label`` in lines of at most ``width`` characters: broken between its comma-separated
    parts (``stage 2`` stays whole), a part longer than ``width`` after its ``=`` and, only
    when that is not enough, inside a word."""
    lines: list[str] = []
    for part in label.split(", "):
        pieces = textwrap.wrap(
            part.replace("=", "= "), width, break_long_words=True, break_on_hyphens=False
        )
        pieces = [p.replace("= ", "=") for p in pieces] or [part]
        if lines and len(lines[-1]) + 2 + len(pieces[0]) <= width:
            lines[-1] = f"{lines[-1]}, {pieces.pop(0)}"
        elif lines:
            lines[-1] += ","
        lines.extend(pieces)
    return "\n".join(lines)
