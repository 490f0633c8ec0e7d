"""The eOGM pipeline: Frames -> ground removal -> measurement grids -> fusion -> dynamic masks.

See docs/decisions.md, "Coordinates and grid", "Evidential masses" and "eOGM generation". Masses are
``(..., 2, H, W)`` with channel 0 = m(O), channel 1 = m(F); grids are indexed ``[row = y, col = x]``
with the ego vehicle at the centre.

The names below load their module on first use, so that ``dpocc.eogm.config`` (the settings,
read whenever a config is composed) does not load torch and the pipeline.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from dpocc.eogm.config import EogmConfig, GroundConfig, MeasurementConfig
    from dpocc.eogm.fusion import TemporalFilter, warp_masses
    from dpocc.eogm.grid import EGO_FOOTPRINT, GridSpec, ego_footprint_mask
    from dpocc.eogm.ground import GroundSegmenter
    from dpocc.eogm.measurement import RayCaster, measurement_masses
    from dpocc.eogm.moving import moving_boxes, points_in_boxes
    from dpocc.eogm.pipeline import (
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

# Where the names of __all__ are defined, the modules without torch first.
_SUBMODULES = ("config", "grid", "moving", "fusion", "ground", "measurement", "pipeline")


def __getattr__(name: str) -> Any:
    if name in __all__:
        for sub in _SUBMODULES:
            module = importlib.import_module(f"{__name__}.{sub}")
            if hasattr(module, name):
                globals()[name] = value = getattr(module, name)
                return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})
