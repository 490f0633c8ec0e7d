"""dpocc's Hydra configs, shipped with the package (package data) and read as ``pkg://dpocc.conf``
(:data:`dpocc.cli.CONF_PATH`). Hydra reads a config package only when it has this file."""
