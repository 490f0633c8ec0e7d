"""A small analytic LiDAR scene for tests, benchmarks and demos of the eOGM pipeline.

Not a simulator: a flat ground plane (z = 0) and oriented boxes moving at constant velocity,
seen by a spinning LiDAR with a Waymo-like geometry (mounted at (1.43, 0, 2.184) m, 64 beams
from -17.6 to +2.5 degrees like the real TOP: docs/decisions.md, "TOP LiDAR calibration"),
rendered by exact ray casting. It yields real :class:`dpocc.sources.frame.Frame` records with
range images, labelled boxes and poses, so the pipeline's answers can be checked against known
geometry. :class:`ToySource` follows the source contract (``segment_names()``,
``frames(name)``; picklable and deterministic).
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np

from dpocc.sources.frame import Boxes, Frame, LidarCalibration, ObjectType

__all__ = ["ToyBox", "ToyScene", "ToySource", "pose_matrix", "toy_calibration"]

_MAX_RANGE = 75.0  # metres; beyond this a beam reports no return (Waymo TOP range)


def pose_matrix(x: float, y: float, yaw: float, z: float = 0.0) -> np.ndarray:
    """``(4, 4)`` world_from_vehicle for a planar pose (metres, radians)."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array(
        [[c, -s, 0.0, x], [s, c, 0.0, y], [0.0, 0.0, 1.0, z], [0.0, 0.0, 0.0, 1.0]],
        dtype=np.float64,
    )


def toy_calibration(
    beams: int = 64,
    position: Sequence[float] = (1.43, 0.0, 2.184),
    yaw: float = 0.0,
    inclination_deg: tuple[float, float] = (-17.6, 2.5),
) -> LidarCalibration:
    """A LiDAR calibration with uniformly spread beams (ascending inclinations, radians)."""
    ext = pose_matrix(position[0], position[1], yaw, position[2])
    lo, hi = (math.radians(v) for v in inclination_deg)
    return LidarCalibration(extrinsic=ext, beam_inclinations=np.linspace(lo, hi, beams))


@dataclass
class ToyBox:
    """An oriented box resting on the ground, in the world frame.

    Attributes:
        center_xy: ``(x, y)`` metres at time 0.
        size: ``(length, width, height)`` metres.
        heading: yaw of the length axis, radians.
        velocity: ``(vx, vy)`` m/s in the world frame.
        type: :class:`ObjectType` value.
        track_id: label id; None for unlabelled structure (walls, buildings).
    """

    center_xy: tuple[float, float]
    size: tuple[float, float, float]
    heading: float = 0.0
    velocity: tuple[float, float] = (0.0, 0.0)
    type: int = int(ObjectType.UNKNOWN)
    track_id: str | None = None

    def center_at(self, t: float) -> np.ndarray:
        """``(3,)`` box centre at time ``t`` seconds."""
        return np.array(
            [
                self.center_xy[0] + self.velocity[0] * t,
                self.center_xy[1] + self.velocity[1] * t,
                0.5 * self.size[2],
            ]
        )


@dataclass
class ToyScene:
    """Boxes on a ground plane and an ego vehicle driving at constant speed and yaw rate.

    Attributes:
        boxes: the scene's boxes.
        ego_speed: m/s along the ego heading.
        ego_yaw_rate: rad/s.
        ego_start: ``(x, y, yaw)`` at time 0.
        ground: whether the ground plane returns beams.
        beams, columns: range-image shape.
        lidar_yaw: yaw of the LiDAR in the vehicle frame (the real TOP is about 148 deg).
        rate_hz: frame rate.
        rolling_shutter: fire each column at its own time within the sweep and report the
            per-pixel poses (``Frame.range_image_pose``), as Waymo does.
    """

    boxes: list[ToyBox] = field(default_factory=list)
    ego_speed: float = 0.0
    ego_yaw_rate: float = 0.0
    ego_start: tuple[float, float, float] = (0.0, 0.0, 0.0)
    ground: bool = True
    beams: int = 64
    columns: int = 2650
    lidar_yaw: float = 0.0
    rate_hz: float = 10.0
    rolling_shutter: bool = False

    def calibration(self) -> LidarCalibration:
        return toy_calibration(self.beams, yaw=self.lidar_yaw)

    def ego_pose(self, t: float) -> np.ndarray:
        """``(4, 4)`` world_from_vehicle at time ``t`` seconds (exact constant-turn motion)."""
        x0, y0, yaw0 = self.ego_start
        w, v = self.ego_yaw_rate, self.ego_speed
        if abs(w) < 1e-12:
            x, y = x0 + v * t * math.cos(yaw0), y0 + v * t * math.sin(yaw0)
        else:
            x = x0 + v / w * (math.sin(yaw0 + w * t) - math.sin(yaw0))
            y = y0 - v / w * (math.cos(yaw0 + w * t) - math.cos(yaw0))
        return pose_matrix(x, y, yaw0 + w * t)

    def _column_times(self, t: float) -> np.ndarray:
        period = 1.0 / self.rate_hz
        c = np.arange(self.columns)
        return t + ((c + 0.5) / self.columns - 0.5) * period

    def render(self, t: float) -> tuple[np.ndarray, np.ndarray | None]:
        """Range image ``(beams, columns, 4)`` float32 at time ``t`` and the per-pixel poses
        ``(beams, columns, 6)`` float32 (or None without rolling shutter)."""
        from dpocc.eogm.rays import RangeImageProjector

        cal = self.calibration()
        proj = RangeImageProjector(cal, self.beams, self.columns)
        if self.rolling_shutter:
            times = self._column_times(t)
            poses = np.stack([self.ego_pose(tc) for tc in times])  # (W, 4, 4)
        else:
            times = np.full(self.columns, t)
            poses = np.broadcast_to(self.ego_pose(t), (self.columns, 4, 4))
        rot = poses[:, :3, :3]
        # World-frame ray origins and unit directions, (B, W, 3).
        dirs = np.einsum("wij,bwj->bwi", rot, proj.directions)
        origin = np.einsum("wij,j->wi", rot, proj.origin) + poses[:, :3, 3]
        origin = np.broadcast_to(origin[None], dirs.shape)
        rng = np.full(dirs.shape[:2], np.inf)
        if self.ground:
            with np.errstate(divide="ignore", invalid="ignore"):
                tg = -origin[..., 2] / dirs[..., 2]
            rng = np.where((dirs[..., 2] < 0) & (tg > 0), tg, rng)
        for box in self.boxes:
            c = (
                box.center_xy[0] + box.velocity[0] * times,
                box.center_xy[1] + box.velocity[1] * times,
            )
            ch, sh = math.cos(box.heading), math.sin(box.heading)
            ox = origin[..., 0] - c[0][None, :]
            oy = origin[..., 1] - c[1][None, :]
            oz = origin[..., 2] - 0.5 * box.size[2]
            lo = [ch * ox + sh * oy, -sh * ox + ch * oy, oz]
            ld = [
                ch * dirs[..., 0] + sh * dirs[..., 1],
                -sh * dirs[..., 0] + ch * dirs[..., 1],
                dirs[..., 2],
            ]
            t_near = np.full(rng.shape, -np.inf)
            t_far = np.full(rng.shape, np.inf)
            for k in range(3):
                half = 0.5 * box.size[k]
                with np.errstate(divide="ignore", invalid="ignore"):
                    t1 = (-half - lo[k]) / ld[k]
                    t2 = (half - lo[k]) / ld[k]
                parallel = np.abs(ld[k]) < 1e-12
                outside = parallel & (np.abs(lo[k]) > half)
                t1 = np.where(parallel, -np.inf, t1)
                t2 = np.where(parallel, np.inf, t2)
                t_near = np.maximum(t_near, np.minimum(t1, t2))
                t_far = np.minimum(t_far, np.maximum(t1, t2))
                t_far = np.where(outside, -np.inf, t_far)
            hit = (t_far >= t_near) & (t_near > 0)
            rng = np.where(hit & (t_near < rng), t_near, rng)
        rng = np.where(rng <= _MAX_RANGE, rng, -1.0)
        image = np.zeros((self.beams, self.columns, 4), dtype=np.float32)
        image[..., 0] = rng
        image[..., 1] = np.where(rng > 0, 1.0, 0.0)
        if not self.rolling_shutter:
            return image, None
        yaw = np.arctan2(poses[:, 1, 0], poses[:, 0, 0])
        pixel_pose = np.zeros((self.beams, self.columns, 6), dtype=np.float32)
        pixel_pose[..., 2] = yaw[None, :]
        pixel_pose[..., 3:6] = poses[None, :, :3, 3]
        return image, pixel_pose

    def labels(self, t: float, pose: np.ndarray) -> Boxes:
        """The labelled boxes at time ``t`` in the vehicle frame of ``pose``."""
        labelled = [b for b in self.boxes if b.track_id is not None]
        if not labelled:
            return Boxes.empty()
        inv = np.linalg.inv(pose)
        centers = np.stack([b.center_at(t) for b in labelled]) @ inv[:3, :3].T + inv[:3, 3]
        ego_yaw = math.atan2(pose[1, 0], pose[0, 0])
        return Boxes(
            center=centers,
            size=np.array([b.size for b in labelled]),
            heading=np.array([b.heading - ego_yaw for b in labelled]),
            type=np.array([b.type for b in labelled]),
            track_id=np.array([b.track_id for b in labelled]),
        )

    def frame(self, index: int, segment: str = "toy") -> Frame:
        """Frame ``index`` (time ``index / rate_hz``)."""
        t = index / self.rate_hz
        pose = self.ego_pose(t)
        image, pixel_pose = self.render(t)
        return Frame(
            segment=segment,
            timestamp_micros=round(t * 1e6),
            world_from_vehicle=pose,
            calibration=self.calibration(),
            boxes=self.labels(t, pose),
            range_image=image,
            range_image_pose=pixel_pose,
        )

    def frames(self, count: int, segment: str = "toy") -> Iterator[Frame]:
        for k in range(count):
            yield self.frame(k, segment)


def _random_scene(rng: np.random.Generator, beams: int, columns: int) -> ToyScene:
    """A street: building walls on both sides, parked and moving cars, pedestrians, a sign."""
    boxes: list[ToyBox] = []
    side = float(rng.uniform(7.0, 10.0))
    for sign in (-1.0, 1.0):
        x = -40.0
        while x < 60.0:
            length = float(rng.uniform(6.0, 15.0))
            gap = float(rng.uniform(1.0, 4.0))
            boxes.append(ToyBox((x + length / 2, sign * (side + 2.0)), (length, 3.0, 6.0)))
            x += length + gap
    n = 0

    def add(kind: ObjectType, xy, size, heading, vel) -> None:
        nonlocal n
        boxes.append(ToyBox(xy, size, heading, vel, int(kind), f"obj{n:03d}"))
        n += 1

    for _ in range(int(rng.integers(2, 5))):  # parked cars along the kerb
        add(
            ObjectType.VEHICLE,
            (rng.uniform(-20, 30), rng.choice([-1, 1]) * (side - 1.5)),
            (4.5, 1.9, 1.6),
            0.0,
            (0.0, 0.0),
        )
    ego_speed = float(rng.uniform(2.0, 8.0))
    # A car in the other lane keeping near the ego (relative speed within 1.5 m/s), so most
    # frames of a segment see a moving object close by.
    add(
        ObjectType.VEHICLE,
        (rng.uniform(-4.0, 6.0), 1.75),
        (4.5, 1.9, 1.6),
        0.0,
        (ego_speed + float(rng.uniform(-1.5, 1.5)), 0.0),
    )
    for _ in range(int(rng.integers(0, 3))):  # oncoming traffic
        add(
            ObjectType.VEHICLE,
            (rng.uniform(10, 60), 1.75),
            (4.5, 1.9, 1.6),
            math.pi,
            (-float(rng.uniform(3.0, 12.0)), 0.0),
        )
    for _ in range(int(rng.integers(1, 4))):  # pedestrians on the pavements
        vx = float(rng.uniform(-1.6, 1.6))
        add(
            ObjectType.PEDESTRIAN,
            (rng.uniform(-15, 25), rng.choice([-1, 1]) * (side + 0.2)),
            (0.6, 0.6, 1.8),
            0.0 if vx >= 0 else math.pi,
            (vx, 0.0),
        )
    add(ObjectType.SIGN, (rng.uniform(0, 20), side - 0.3), (0.2, 0.6, 2.5), 0.0, (0.0, 0.0))
    return ToyScene(
        boxes=boxes,
        ego_speed=ego_speed,
        ego_yaw_rate=float(rng.uniform(-0.05, 0.05)),
        ego_start=(0.0, -1.75, 0.0),
        beams=beams,
        columns=columns,
    )


class ToySource:
    """Random street scenes as a Frame source (the source contract of ``dpocc.sources``).

    Args:
        num_segments: number of segments.
        frames_per_segment: frames per segment (10 Hz).
        seed: scene seed; segment ``i`` depends only on ``(seed, i)``.
        beams, columns: range-image shape.
        fail_segment: for tests of interrupted runs: raise RuntimeError after a few frames of
            the segment with this name (None: never).
    """

    def __init__(
        self,
        num_segments: int = 2,
        frames_per_segment: int = 30,
        seed: int = 0,
        beams: int = 32,
        columns: int = 512,
        fail_segment: str | None = None,
    ) -> None:
        if num_segments < 1 or frames_per_segment < 1:
            raise ValueError(
                f"ToySource needs num_segments >= 1 and frames_per_segment >= 1, got "
                f"{num_segments} and {frames_per_segment}"
            )
        self.num_segments = int(num_segments)
        self.frames_per_segment = int(frames_per_segment)
        self.seed = int(seed)
        self.beams = int(beams)
        self.columns = int(columns)
        self.fail_segment = fail_segment

    def segment_names(self) -> list[str]:
        return [f"toy-{self.seed:03d}-{i:03d}" for i in range(self.num_segments)]

    def scene(self, name: str) -> ToyScene:
        names = self.segment_names()
        if name not in names:
            raise KeyError(f"unknown segment {name!r}; this source has {names}")
        index = names.index(name)
        rng = np.random.default_rng([self.seed, index, zlib.crc32(b"toy")])
        return _random_scene(rng, self.beams, self.columns)

    def frames(self, name: str) -> Iterator[Frame]:
        scene = self.scene(name)
        for k in range(self.frames_per_segment):
            if name == self.fail_segment and k == min(3, self.frames_per_segment - 1):
                raise RuntimeError(f"ToySource: simulated failure in segment {name!r}")
            yield scene.frame(k, name)
