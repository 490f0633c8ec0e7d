"""What the Hydra entry points (``dpocc.train``, ``dpocc.generate``) share on the command line.

- :data:`CONF_PATH`: the configs as a package, ``pkg://dpocc.conf`` (``dpocc/conf/``, package
  data of the wheel), so that the console scripts (``dpocc-train``, ``dpocc-generate``) find them
  from any working directory and from an installed wheel (a relative ``config_path`` made Hydra
  look for a ``conf`` package next to the caller). :data:`CONF_DIR` is the same folder as a
  path, for listing its options. A user adds config folders of their own with
  ``hydra.searchpath=[file:///my/confs]`` (README, "Training").
- :func:`train`, :func:`generate`: the console scripts. Tab completion (``-sc``) and ``--help``
  only compose configs, so they are answered without importing torch and Lightning (about 1 s
  a Tab instead of 10 on a 2-core machine); anything else runs :func:`dpocc.train.main` or
  :func:`dpocc.generate.main`.
- The ``dpocc.groups`` resolver: ``${dpocc.groups:train}`` lists the config groups that
  ``dpocc/conf/train.yaml``'s defaults list reads, each with its options and default. The
  ``--help`` templates of ``train.yaml`` and ``generate.yaml`` use it, so that each entry point's
  help lists its own groups only (Hydra's ``$APP_CONFIG_GROUPS`` lists every folder of
  ``dpocc/conf/``).
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path

from omegaconf import OmegaConf

__all__ = [
    "CONF_DIR",
    "CONF_MODULE",
    "CONF_PATH",
    "config_groups",
    "generate",
    "groups_help",
    "train",
]

CONF_MODULE = "dpocc.conf"
CONF_PATH = f"pkg://{CONF_MODULE}"
CONF_DIR = Path(__file__).resolve().parent / "conf"
# Hydra flags that compose the config and print, never running the task.
_CONFIG_ONLY_FLAGS = ("-sc", "--shell-completion", "-h", "--help", "--hydra-help", "--version")


def _config_only(argv: Sequence[str]) -> bool:
    return any(a in _CONFIG_ONLY_FLAGS or a.startswith("--shell-completion=") for a in argv)


def _hydra_without_task(config_name: str) -> None:
    import hydra

    def task(cfg: object) -> None:  # never called for the flags above
        raise RuntimeError("dpocc.cli: a config-only call reached the task")

    hydra.main(version_base="1.3", config_path=CONF_PATH, config_name=config_name)(task)()


def train() -> None:
    """``dpocc-train``: :func:`dpocc.train.main`, or Hydra's completion and help alone."""
    if _config_only(sys.argv[1:]):
        _hydra_without_task("train")
        return
    from dpocc.train import main

    main()


def generate() -> None:
    """``dpocc-generate``: :func:`dpocc.generate.main`, or Hydra's completion and help alone."""
    if _config_only(sys.argv[1:]):
        _hydra_without_task("generate")
        return
    from dpocc.generate import main

    main()


def config_groups(config_name: str, conf_dir: str | Path = CONF_DIR) -> dict[str, str | None]:
    """The config groups a primary config reads: group -> default option, in the order of its
    defaults list. Entries whose option is an interpolation (``model_size@model:
    ${size}/${model}``, picked by other choices) are not groups a user sets and are left out, and
    so are Hydra's own (``hydra/...``: how Hydra runs, not what the entry point reads)."""
    defaults = OmegaConf.to_container(OmegaConf.load(Path(conf_dir) / f"{config_name}.yaml"))
    groups: dict[str, str | None] = {}
    for entry in defaults.get("defaults", []):
        if not isinstance(entry, dict):  # _self_ or a plain config
            continue
        for key, option in entry.items():
            if isinstance(option, str) and "${" in option:
                continue
            group = key.split("@")[0].removeprefix("override ").removeprefix("optional ")
            group = group.strip().lstrip("/")
            if not group.startswith("hydra/"):
                groups[group] = option
    return groups


def groups_help(config_name: str, conf_dir: str | Path = CONF_DIR) -> str:
    """One line per group of ``config_name``: ``group: a, b, c (default: a)``."""
    lines = []
    for group, default in config_groups(config_name, conf_dir).items():
        options = sorted(p.stem for p in (Path(conf_dir) / group).glob("*.yaml"))
        lines.append(f"{group}: {', '.join(options)} (default: {default or 'none'})")
    return "\n".join(lines)


if not OmegaConf.has_resolver("dpocc.groups"):
    OmegaConf.register_new_resolver("dpocc.groups", groups_help)
