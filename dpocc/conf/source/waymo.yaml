# Waymo Open Dataset v2 (parquet): TOP LiDAR range images with per-pixel poses, boxes and
# poses, read with pyarrow. hydra.utils.instantiate(cfg.source) ->
# dpocc.sources.waymo.WaymoSource. Documentation: docs/waymo.md. Every setting (root, split,
# segments, return_index), its default and its documentation are fields of WaymoConfig in
# dpocc/schema.py, the structured config below; only root has none:
#   python -m dpocc.generate source=waymo source.root=/data/waymo_open_dataset_v_2_0_0
defaults:
  - /schema/source/waymo@_here_
