# Waymo Open Dataset v2 (parquet): TOP LiDAR range images with per-pixel poses, boxes and
# poses, read with pyarrow. hydra.utils.instantiate(cfg.source) ->
# dpocc.sources.waymo.WaymoSource. Documentation: docs/waymo.md; sources: docs/decisions.md,
# "Waymo Open Dataset".
#   python -m dpocc.generate source=waymo source.root=/data/waymo_open_dataset_v_2_0_0
_target_: dpocc.sources.waymo.WaymoSource
# Directory holding {split}/{component}/{segment_context_name}.parquet for the components
# lidar, lidar_calibration, lidar_pose, lidar_box, vehicle_pose. Mandatory.
root: ???
# Sub-directory of root: training, validation or testing. dpocc's own train/val/test split is
# made by segment in the generate config (dataset.split; docs/decisions.md, "Split by segment").
split: training
# null = every segment of the split (sorted); or a list of segment context names, in order.
segments: null
# 1 = first return: the paper's input is the TOP LiDAR's first return;
# 2 = second return (same per-pixel pose).
return_index: 1
