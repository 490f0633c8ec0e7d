# The embedded synthetic data source: a procedural city, traffic and a Waymo-TOP-like LiDAR.
# hydra.utils.instantiate(cfg.source) -> dpocc.sources.sim.SimSource. Documentation:
# docs/simulator.md. Every setting, its default and its documentation are fields of SimConfig
# and its sections (SceneConfig, AgentsConfig, LidarConfig) in dpocc/sources/sim/config.py, the
# structured config below; `python -m dpocc.generate --cfg job` prints them all. Ranges are
# [low, high] pairs drawn per segment, street or agent.
defaults:
  - /schema/source/sim@_here_
