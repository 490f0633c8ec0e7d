"""dpocc's Hydra configs, shipped with the package (package data) and read as ``pkg://dpocc.conf``.
Hydra reads a config package only when it has this file.

- :data:`CONF_MODULE`: the package (``hydra.initialize_config_module``);
- :data:`CONF_PATH`: its Hydra search-path form (``hydra.main(config_path=...)``);
- :data:`CONF_DIR`: the same folder as a file path (listing options, pipeline presets);
- the ``dpocc.groups`` resolver: ``${dpocc.groups:train}`` lists the config groups that
  ``train.yaml``'s defaults list reads, each with its options and default. The ``--help``
  templates of ``train.yaml`` and ``generate.yaml`` use it, so that each entry point's help lists
  its own groups only (Hydra's ``$APP_CONFIG_GROUPS`` lists every folder here).
"""

from pathlib import Path

from omegaconf import OmegaConf

__all__ = ["CONF_DIR", "CONF_MODULE", "CONF_PATH", "config_groups", "groups_help"]

CONF_MODULE = "dpocc.conf"
CONF_PATH = f"pkg://{CONF_MODULE}"
CONF_DIR = Path(__file__).resolve().parent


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
