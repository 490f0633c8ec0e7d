"""A misspelt setting (``loss.alpah=1``), group option (``model=prednett``) or a Hydra choice
whose optional dependency is missing, refused before the run in one line with the closest names,
instead of Hydra's multi-line message (:func:`unknown_override`; the entry points call
:func:`refuse_unknown_overrides` first). Importing this module does not import torch.
"""

from __future__ import annotations

import difflib
import sys
from collections.abc import Sequence
from pathlib import Path

from dpocc.conf import CONF_DIR, CONF_MODULE, config_groups

__all__ = ["refuse_unknown_overrides", "unknown_override"]


def _leaf_keys(node: object, prefix: str = "") -> list[str]:
    from omegaconf import DictConfig

    keys = []
    if isinstance(node, DictConfig):
        for key in node.keys():
            path = f"{prefix}{key}"
            keys.append(path)
            child = node._get_node(key)
            if isinstance(child, DictConfig):
                keys += _leaf_keys(child, f"{path}.")
    return keys


def unknown_override(config_name: str, argv: Sequence[str]) -> str | None:
    """The one-line refusal of the first override of ``argv`` that names a setting the config
    ``config_name`` does not have (without ``+``), or an option its group does not have, with
    the closest names; None when every override names something that exists (or one does not
    parse: Hydra reports that itself; or ``hydra.searchpath`` adds config folders, whose groups,
    options and keys Hydra checks). Hydra's own keys (``hydra.*``, ``hydra/...``), ``+`` and
    ``~`` overrides are left to Hydra."""
    from hydra import compose, initialize_config_module
    from hydra.core.override_parser.overrides_parser import OverridesParser

    args = [a for a in argv if not a.startswith("-")]
    try:
        overrides = OverridesParser.create().parse_overrides(args)
    except Exception:  # Hydra's parser reports its own syntax errors
        return None
    for o in overrides:
        option = "" if o.is_sweep_override() else str(o.value())
        missing = _missing_extra(o.key_or_group, option)
        if missing:
            return missing
    if any(o.key_or_group == "hydra.searchpath" for o in overrides):
        return None  # the user's config folders: Hydra checks their groups, options and keys
    groups = config_groups(config_name)
    picks, swept = [], set()
    for o in overrides:
        key = o.key_or_group
        if o.is_add() or o.is_delete() or key.startswith("hydra"):
            continue
        if key in groups:
            options = sorted(p.stem for p in (Path(CONF_DIR) / key).glob("*.yaml"))
            values = list(o.sweep_string_iterator()) if o.is_sweep_override() else [o.value()]
            for value in values:
                if str(value) not in options and value is not None:
                    close = difflib.get_close_matches(str(value), options, n=1)
                    hint = f" (did you mean {key}={close[0]}?)" if close else ""
                    return (
                        f"{key}={value}: Could not find '{key}/{value}'{hint}; {key} is one of "
                        f"{', '.join(options)}"
                    )
            if o.is_sweep_override():
                swept.add(key)
            else:
                picks.append(o.input_line)
    if swept:  # a swept group (and size, which picks the widths) changes what model.* holds
        swept |= {"model"} if swept & {"model", "size"} else set()
    with initialize_config_module(CONF_MODULE, version_base="1.3"):
        cfg = compose(config_name, overrides=picks)
    known = None
    for o in overrides:
        key = o.key_or_group
        if o.is_add() or o.is_delete() or key.startswith("hydra") or key in groups:
            continue
        if key.split(".")[0] in swept:
            continue
        if not _has(cfg, key):
            known = known if known is not None else _leaf_keys(cfg) + list(groups)
            close = difflib.get_close_matches(key, known, n=1, cutoff=0.7)
            guess = f"{close[0]}=" if close and close[0] in groups else (close or [""])[0]
            hint = f" (did you mean {guess}?)" if close else ""
            return f"{key}: no such setting{hint}; to add a new one, write +{o.input_line}"
    return None


# Hydra choices that need an optional dependency: (group, option) -> (module, extra).
_EXTRAS = {
    ("hydra/sweeper", "optuna"): ("optuna", "search"),
    ("hydra/launcher", "slurm"): ("hydra_plugins.hydra_submitit_launcher", "cluster"),
    ("hydra/launcher", "local"): ("hydra_plugins.hydra_submitit_launcher", "cluster"),
}


def _missing_extra(group: str, option: str) -> str | None:
    """The refusal of a Hydra choice whose optional dependency is not installed."""
    import importlib.util

    need = _EXTRAS.get((group, option))
    if need is None:
        return None
    try:
        found = importlib.util.find_spec(need[0]) is not None
    except ModuleNotFoundError:
        found = False
    if found:
        return None
    return (
        f"{group}={option} needs dpocc's optional dependencies '{need[1]}': "
        f"pip install 'dpocc[{need[1]}]' (or, in a checkout, pip install -e '.[{need[1]}]')"
    )


def _has(cfg: object, key: str) -> bool:
    """Whether the dotted ``key`` names a node of ``cfg``, without resolving any value (values
    may interpolate ``${hydra:...}``, unset outside Hydra's run)."""
    from omegaconf import DictConfig

    node = cfg
    for part in key.split("."):
        if not isinstance(node, DictConfig):
            return True  # inside a list or a value: Hydra checks it
        child = node._get_node(part, validate_access=False)
        if child is None:
            return False
        node = child
    return True


def refuse_unknown_overrides(config_name: str, prog: str) -> None:
    """Exit with status 1 and :func:`unknown_override`'s line when ``sys.argv`` has one."""
    message = unknown_override(config_name, sys.argv[1:])
    if message is not None:
        print(f"{prog}: error: {message}", file=sys.stderr, flush=True)
        raise SystemExit(1)
