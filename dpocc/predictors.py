"""Who each predictor is, in one place: the networks and the no-learning baselines, with the
name tables and figures give them, their kind, their row of the paper's Table I, their figure
style, and the order of the tables.

A result's ``model`` is a network's class name (``DoubleProng``, what ``metrics.json`` and
``<split>_metrics.json`` record) or a baseline's key (``persistence``); :func:`predictor` finds
either. :mod:`dpocc.viz`, :mod:`dpocc.report`, :mod:`dpocc.sweeps` and :mod:`dpocc.baselines`
read their names, styles, order and paper values from here; a new network or baseline is one
entry of :data:`PREDICTORS` (``tests/test_predictors.py`` checks the entries against the configs
and the baseline functions). Importing this module imports neither torch nor numpy.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

__all__ = [
    "PREDICTORS",
    "Predictor",
    "baseline_keys",
    "baseline_names",
    "baseline_styles",
    "is_baseline",
    "network_names",
    "network_order",
    "paper_table",
    "predictor",
]


@dataclass(frozen=True)
class Predictor:
    """One predictor.

    Attributes:
        key: its config name: ``model=<key>`` for a network (``dpocc/conf/model/<key>.yaml``),
            ``--baseline <key>`` for a baseline.
        name: its name in tables and figures.
        kind: ``network`` or ``baseline``.
        model: what a result's ``model`` field holds: the network's class name, the
            baseline's key.
        paper: the paper's Table I row (parameters as printed, MSE x1e-2, dynamic MSE x1e-3,
            IS), or None for a predictor the paper does not have.
        style: matplotlib keywords of its curves (baselines: dashed, in greys; networks take
            the colour cycle).
    """

    key: str
    name: str
    kind: str
    model: str
    paper: tuple[str, float, float, float] | None = None
    style: dict[str, Any] = field(default_factory=dict)


# Table order: the paper's networks as its Table I lists them, the recurrent-free ones, then the
# baselines from the simplest. Paper values: docs/decisions.md, "Table I".
PREDICTORS: tuple[Predictor, ...] = (
    Predictor("double_prong", "Double-prong", "network", "DoubleProng", ("1.8M", 3.17, 2.03, 5.86)),
    Predictor("mim", "MIM", "network", "MIM", ("6.8M", 3.41, 2.23, 6.86)),
    Predictor("predrnnpp", "PredRNN++", "network", "PredRNNpp", ("1.8M", 3.45, 2.38, 7.08)),
    Predictor("prednet", "PredNet", "network", "PredNet", ("1.2M", 3.50, 2.53, 7.58)),
    Predictor("simvp", "SimVP-gSTA", "network", "SimVP"),
    Predictor("tau", "TAU", "network", "TAU"),
    Predictor(
        "persistence",
        "Persistence",
        "baseline",
        "persistence",
        None,
        {"color": "0.25", "marker": "s"},
    ),
    Predictor(
        "ego_persistence",
        "Ego persistence",
        "baseline",
        "ego_persistence",
        None,
        {"color": "0.5", "marker": "^"},
    ),
    Predictor("vacuous", "Vacuous", "baseline", "vacuous", None, {"color": "0.7", "marker": "x"}),
    # the one that moves objects: darkest
    Predictor(
        "constant_velocity",
        "Constant velocity",
        "baseline",
        "constant_velocity",
        None,
        {"color": "0.0", "marker": "d"},
    ),
)

_BY_MODEL = {p.model: p for p in PREDICTORS}
_BY_KEY = {p.key: p for p in PREDICTORS}


def predictor(name: str) -> Predictor | None:
    """The predictor whose result ``model`` (class name or baseline key) or config key is
    ``name``; None for one the registry does not know (a user's own network)."""
    return _BY_MODEL.get(name) or _BY_KEY.get(name)


def is_baseline(model: str) -> bool:
    found = predictor(model)
    return found is not None and found.kind == "baseline"


def network_names() -> dict[str, str]:
    """Class name -> display name of the networks."""
    return {p.model: p.name for p in PREDICTORS if p.kind == "network"}


def network_order() -> list[str]:
    """The networks' class names in table order."""
    return [p.model for p in PREDICTORS if p.kind == "network"]


def baseline_keys() -> tuple[str, ...]:
    """The baselines' keys in table order."""
    return tuple(p.key for p in PREDICTORS if p.kind == "baseline")


def baseline_names() -> dict[str, str]:
    """Key -> display name of the baselines."""
    return {p.key: p.name for p in PREDICTORS if p.kind == "baseline"}


def baseline_styles() -> dict[str, dict[str, Any]]:
    """Key -> matplotlib style of the baselines' curves."""
    return {p.key: dict(p.style) for p in PREDICTORS if p.kind == "baseline"}


def paper_table() -> dict[str, tuple[str, float, float, float]]:
    """Class name -> the paper's Table I row, for the networks the paper has."""
    return {p.model: p.paper for p in PREDICTORS if p.paper is not None}
