"""Waymo Open Dataset v2 (parquet) support: the ``WaymoSource`` reader and a writer.

``WaymoSource(root, split, segments, return_index)`` yields :class:`dpocc.sources.frame.Frame`
records of the TOP LiDAR (range image, per-pixel pose, frame pose, calibration, boxes) from
``{root}/{split}/{component}/{segment}.parquet``; pyarrow only, no TensorFlow.
``write_segment_v2`` writes Frames, e.g. simulated ones, in the same layout;
``python -m dpocc.sources.waymo export`` does it for the simulator. See ``docs/waymo.md``.
"""

from dpocc.sources.waymo.reader import SegmentReader, WaymoSource
from dpocc.sources.waymo.schema import COMPONENTS, TOP, WaymoFormatError, component_schema
from dpocc.sources.waymo.writer import (
    export_simulated,
    points_in_box_counts,
    pose_to_euler,
    write_segment_v2,
)

__all__ = [
    "COMPONENTS",
    "TOP",
    "SegmentReader",
    "WaymoFormatError",
    "WaymoSource",
    "component_schema",
    "export_simulated",
    "points_in_box_counts",
    "pose_to_euler",
    "write_segment_v2",
]
