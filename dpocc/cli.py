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
- Before the task, :func:`dpocc.overrides.refuse_unknown_overrides`: a misspelt key or option
  in one line.
- The ``dpocc.groups`` resolver of the ``--help`` templates: :mod:`dpocc.conf`.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

from dpocc.conf import CONF_DIR, CONF_MODULE, CONF_PATH, config_groups, groups_help
from dpocc.overrides import refuse_unknown_overrides, unknown_override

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
