"""What the Hydra entry points (``dpocc.train``, ``dpocc.generate``) share on the command line.

- :data:`CONF_PATH` (from :mod:`dpocc.conf`): the configs as a package, ``pkg://dpocc.conf``
  (``dpocc/conf/``, package data of the wheel), so that the console scripts (``dpocc-train``,
  ``dpocc-generate``) find them from any working directory and from an installed wheel (a
  relative ``config_path`` made Hydra look for a ``conf`` package next to the caller).
  :data:`CONF_DIR` is the same folder as a path, for listing its options. A user adds config
  folders of their own with ``hydra.searchpath=[file:///my/confs]`` (README, "Training").
- :func:`train`, :func:`generate`: the console scripts. Tab completion (``-sc``) and ``--help``
  only compose configs, so they are answered without importing torch and Lightning (about 1 s
  a Tab instead of 10 on a 2-core machine); anything else runs :func:`dpocc.train.main` or
  :func:`dpocc.generate.main`.
- :func:`unknown_override`: a misspelt key (``loss.alpah=1``) or group option
  (``model=prednett``) is refused before the run in one line with the closest names, instead of
  Hydra's multi-line message.
- The ``dpocc.groups`` resolver of the ``--help`` templates: :mod:`dpocc.conf`.
"""

from __future__ import annotations

import difflib
import sys
from collections.abc import Sequence
from pathlib import Path

from dpocc.conf import CONF_DIR, CONF_MODULE, CONF_PATH, config_groups, groups_help

__all__ = [
    "CONF_DIR",
    "CONF_MODULE",
    "CONF_PATH",
    "config_groups",
    "generate",
    "groups_help",
    "refuse_unknown_overrides",
    "train",
    "unknown_override",
]

# Hydra flags that compose the config and print, never running the task.
_CONFIG_ONLY_FLAGS = ("-sc", "--shell-completion", "-h", "--help", "--hydra-help", "--version")


def _config_only(argv: Sequence[str]) -> bool:
    return any(a in _CONFIG_ONLY_FLAGS or a.startswith("--shell-completion=") for a in argv)


def _hydra_without_task(config_name: str) -> None:
    import hydra

    def task(cfg: object) -> None:  # never called for the flags above
        raise RuntimeError("dpocc.cli: a config-only call reached the task")

    hydra.main(version_base="1.3", config_path=CONF_PATH, config_name=config_name)(task)()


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
    parse: Hydra reports that itself). Hydra's own keys (``hydra.*``, ``hydra/...``), ``+`` and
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


def train() -> None:
    """``dpocc-train``: :func:`dpocc.train.main`, or Hydra's completion and help alone."""
    if _config_only(sys.argv[1:]):
        _hydra_without_task("train")
        return
    refuse_unknown_overrides("train", "dpocc.train")
    from dpocc.train import main

    main()


def generate() -> None:
    """``dpocc-generate``: :func:`dpocc.generate.main`, or Hydra's completion and help alone."""
    if _config_only(sys.argv[1:]):
        _hydra_without_task("generate")
        return
    refuse_unknown_overrides("generate", "dpocc.generate")
    from dpocc.generate import main

    main()
