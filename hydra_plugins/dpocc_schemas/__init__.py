"""dpocc's structured configs in Hydra's ConfigStore (:func:`dpocc.schema.register`).

Hydra imports every module of the ``hydra_plugins`` namespace package when it starts, before it
composes a config, so ``dpocc/conf/generate.yaml`` and ``source/sim.yaml`` find the schemas they
extend however the configs are read: the entry points (``pkg://dpocc.conf``), the compose API,
a folder of configs. Importing dpocc.schema loads neither torch nor the pipeline.
"""

from dpocc.schema import register

register()
