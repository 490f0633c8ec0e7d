"""The synthetic driving world and LiDAR simulator (the embedded default data source).

``SimSource(...).frames(name)`` yields :class:`dpocc.sources.frame.Frame` records shaped like the
Waymo Open Dataset's TOP LiDAR frames; see ``docs/simulator.md``.
"""

from dpocc.sources.sim.config import (
    AgentsConfig,
    ConfigError,
    CyclistConfig,
    EgoConfig,
    LidarConfig,
    PedestrianConfig,
    SceneConfig,
    SimConfig,
    VehicleConfig,
)
from dpocc.sources.sim.lidar import LidarModel, Scan
from dpocc.sources.sim.primitives import Primitives
from dpocc.sources.sim.source import FrameTruth, SimSegment, SimSource
from dpocc.sources.sim.world import Ground

__all__ = [
    "AgentsConfig",
    "ConfigError",
    "CyclistConfig",
    "EgoConfig",
    "FrameTruth",
    "Ground",
    "LidarConfig",
    "LidarModel",
    "PedestrianConfig",
    "Primitives",
    "Scan",
    "SceneConfig",
    "SimConfig",
    "SimSegment",
    "SimSource",
    "VehicleConfig",
]
