"""The eOGM pipeline: Frames -> ground removal -> measurement grids -> fusion -> dynamic masks.

See docs/decisions.md, "Coordinates and grid", "Evidential masses" and "eOGM generation". Masses are
``(..., 2, H, W)`` with channel 0 = m(O), channel 1 = m(F); grids are indexed ``[row = y, col = x]``
with the ego vehicle at the centre.
"""

from dpocc.eogm.fusion import TemporalFilter, warp_masses
from dpocc.eogm.grid import EGO_FOOTPRINT, GridSpec, ego_footprint_mask
from dpocc.eogm.ground import GroundConfig, GroundSegmenter
from dpocc.eogm.measurement import MeasurementConfig, RayCaster, measurement_masses
from dpocc.eogm.moving import moving_boxes, points_in_boxes
from dpocc.eogm.pipeline import (
    EogmConfig,
    EogmPipeline,
    FrameOutput,
    SegmentArrays,
    process_segment,
    to_float16_masses,
)

__all__ = [
    "EGO_FOOTPRINT",
    "EogmConfig",
    "EogmPipeline",
    "FrameOutput",
    "GridSpec",
    "GroundConfig",
    "GroundSegmenter",
    "MeasurementConfig",
    "RayCaster",
    "SegmentArrays",
    "TemporalFilter",
    "ego_footprint_mask",
    "measurement_masses",
    "moving_boxes",
    "points_in_boxes",
    "process_segment",
    "to_float16_masses",
    "warp_masses",
]
