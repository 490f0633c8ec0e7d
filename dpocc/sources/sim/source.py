"""``SimSource``: the embedded synthetic data source, and ``SimSegment``, one simulated segment.

A segment is fully determined by ``(seed, name)``: the city, the traffic and the scenery are
drawn from ``numpy`` generators seeded with ``SeedSequence([seed, crc32(name), ...])`` and the
LiDAR noise of frame ``k`` from its own stream, so frames can be produced in any process and
any order with identical results.
"""

from __future__ import annotations

import math
import re
import zlib
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from dpocc.sources.frame import Boxes, Frame
from dpocc.sources.sim.agents import DT, EGO_CENTER_OFFSET, TrajectoryTable
from dpocc.sources.sim.config import (
    AgentsConfig,
    ConfigError,
    LidarConfig,
    SceneConfig,
    SimConfig,
    coerce,
)
from dpocc.sources.sim.lidar import FRAME_PERIOD_S, LidarModel, pose_matrix
from dpocc.sources.sim.primitives import (
    PrimitiveBuilder,
    Primitives,
    cyclist_parts,
    pedestrian_parts,
    vehicle_parts,
)
from dpocc.sources.sim.scenery import StaticScene, build_scenery
from dpocc.sources.sim.traffic import simulate_traffic
from dpocc.sources.sim.world import City, build_city

__all__ = ["FrameTruth", "SimSegment", "SimSource"]

_NAME = re.compile(r"^sim-(\d+)-(\d{4,})$")
BASE_TIME_US = 1_600_000_000_000_000


@dataclass
class FrameTruth:
    """Ground truth of one frame, aligned with ``Frame.boxes`` (all labelled objects first).

    Attributes:
        track_id: ``(n,)`` str, as in the boxes.
        speed: ``(n,)`` true speed, m/s (0 for static objects).
        time_s: ``(n,)`` time (s from the first frame) at which each box was taken: the moment
            the spinning sensor swept over the object's centre.
        world_center: ``(n, 3)`` box centres in the world frame, m.
        world_heading: ``(n,)`` box headings in the world frame, rad.
        obj_index: ``(n,)`` index into the frame's object table (``Scan.hit_obj`` values).
        num_points: ``(n,)`` LiDAR returns on each object.
    """

    track_id: np.ndarray
    speed: np.ndarray
    time_s: np.ndarray
    world_center: np.ndarray
    world_heading: np.ndarray
    obj_index: np.ndarray
    num_points: np.ndarray


class SimSegment:
    """One simulated driving segment: city, traffic, scenery and the LiDAR."""

    def __init__(self, source: SimSource, name: str):
        self.source = source
        self.name = name
        self.entropy = (int(source.seed), zlib.crc32(name.encode()))
        self.frames_count = source.frames_per_segment
        self.lidar = LidarModel(source.lidar)
        extent = (
            source.agents.vehicle.max_speed * (self.frames_count * DT + source.agents.warmup_s)
            + source.agents.active_radius_m
            + 300.0
        )
        self.city: City = build_city(source.scene, self.entropy, extent)
        self.trajectories, self.ego, self.warmup_steps = simulate_traffic(
            self.city, source.agents, self.entropy, self.frames_count
        )
        steps = self.warmup_steps + np.arange(0, self.frames_count + 1, 5)
        _, ex, ey, _ = self.ego.pose_at(steps.astype(float))
        self.ego_path = np.stack([np.atleast_1d(ex), np.atleast_1d(ey)], axis=1)
        self.scenery: StaticScene = build_scenery(
            self.city,
            self.ego_path,
            self.entropy,
            source.scene.decoration_radius_m,
            source.scene.block_style_weights,
            source.scene.parking_occupancy,
        )
        self._tracks = TrajectoryTable(self.trajectories)
        self._parts = {}
        for tr in self.trajectories:
            ag = tr.agent
            if ag.cls == "pedestrian":
                parts = pedestrian_parts(ag.size[1], ag.size[2])
            elif ag.cls == "cyclist":
                parts = cyclist_parts(*ag.size)
            else:
                parts = vehicle_parts(*ag.size, ag.body, ag.paint)
            self._parts[ag.uid] = parts
        self.start_time_us = (
            BASE_TIME_US + (zlib.crc32(f"{source.seed}/{name}".encode()) % 1_000_000) * 1_000_000
        )

    # ------------------------------------------------------------------ poses
    def ego_state(self, t: np.ndarray):
        """Ego vehicle-frame pose at times ``t`` (s from the first frame): ``(n, 6)`` roll,
        pitch, yaw, x, y, z of the rear-axle origin."""
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        _, cx, cy, h = self.ego.pose_at(self.warmup_steps + t / DT)
        cx, cy, h = (
            np.broadcast_to(cx, t.shape),
            np.broadcast_to(cy, t.shape),
            np.broadcast_to(h, t.shape),
        )
        x = cx - EGO_CENTER_OFFSET * np.cos(h)
        y = cy - EGO_CENTER_OFFSET * np.sin(h)
        g = self.city.ground
        z = g.height(x, y)
        gx, gy = g.gradient(x, y)
        gf = gx * np.cos(h) + gy * np.sin(h)
        gl = -gx * np.sin(h) + gy * np.cos(h)
        pitch = -np.arctan(gf)
        roll = np.arctan(gl)
        yaw = (h + np.pi) % (2 * np.pi) - np.pi
        return np.stack([roll, pitch, yaw, x, y, z], axis=1)

    def frame_pose(self, k: int) -> np.ndarray:
        """``(4, 4)`` world_from_vehicle of frame ``k``."""
        return pose_matrix(*self.ego_state(np.array([k * FRAME_PERIOD_S]))[0])

    # ------------------------------------------------------------------ objects
    def _objects(self, k: int, frame_pose: np.ndarray, col_pose: np.ndarray):
        """Labelled objects and primitives of frame ``k`` (agents at their sweep time)."""
        lid = self.lidar
        w = lid.columns
        t_k = k * FRAME_PERIOD_S
        step_k = self.warmup_steps + k
        inv = np.linalg.inv(frame_pose)
        sensor_v = lid.calibration.extrinsic[:3, 3]
        rng_max = lid.cfg.max_range_m + 15.0
        fx, fy = frame_pose[0, 3], frame_pose[1, 3]
        frame_yaw = math.atan2(frame_pose[1, 0], frame_pose[0, 0])
        dyaw = (col_pose[:, 2] - frame_yaw + np.pi) % (2 * np.pi) - np.pi
        objs = []  # (type, track_id, center_world(3), size, heading_world, speed, time)
        static = self.scenery
        for so in static.objects:
            if math.hypot(so.center[0] - fx, so.center[1] - fy) < rng_max:
                objs.append(
                    (
                        so.type,
                        so.track_id,
                        np.array(so.center),
                        so.size,
                        so.heading,
                        0.0,
                        t_k,
                        ("static", len(objs)),
                    )
                )
        static_map = {}
        for i, o in enumerate(objs):
            static_map[o[1]] = i
        pb = PrimitiveBuilder()
        g = self.city.ground
        tracks = self._tracks
        everyone = np.arange(len(self.trajectories))
        present, xs, ys, _ = tracks.pose_at(everyone, np.full(len(everyone), float(step_k)))
        near, psi = [], []
        for r in np.nonzero(present)[0].tolist():
            x, y = float(xs[r]), float(ys[r])
            if math.hypot(x - fx, y - fy) > rng_max:
                continue
            pv = inv @ np.array([x, y, 0.0, 1.0])
            near.append(r)
            psi.append(math.atan2(pv[1] - sensor_v[1], pv[0] - sensor_v[0]))
        # each agent at the sweep time of its centre (rolling shutter)
        cols = np.round(lid.column_of(np.array(psi), dyaw)).astype(np.int64) % w
        offset = lid.col_offset_s[cols]
        rows = np.array(near, dtype=np.int64)
        sweep = step_k + offset / DT
        present, xs, ys, hs = tracks.pose_at(rows, sweep)
        _, _, vs = tracks.state_at(rows, sweep)
        zbs = g.surface(xs, ys)
        for n, r in enumerate(near):
            if not present[n]:
                continue
            ag = self.trajectories[r].agent
            x, y, h, zb = float(xs[n]), float(ys[n]), float(hs[n]), float(zbs[n])
            L, W, H = ag.size
            idx = len(objs)
            objs.append(
                (
                    ag.object_type,
                    _track_id(ag),
                    np.array([x, y, zb + H / 2]),
                    (L, W, H),
                    h,
                    float(vs[n]),
                    t_k + float(offset[n]),
                    ("agent", ag.uid),
                )
            )
            pb.add_parts(self._parts[ag.uid], x, y, h, zb, obj=idx)
        # static primitives: remap labelled objects to this frame's indices
        sp = static.prims
        keep = np.hypot(sp.cx - fx, sp.cy - fy) - sp.bound_radius < rng_max
        sprims = sp.take(np.nonzero(keep)[0])
        if len(sprims):
            remap = np.full(max(len(static.objects), 1), -1, dtype=np.int32)
            for i, so in enumerate(static.objects):
                remap[i] = static_map.get(so.track_id, -1)
            lab = sprims.obj >= 0
            sprims.obj = np.where(lab, remap[np.maximum(sprims.obj, 0)], -1).astype(np.int32)
        prims = Primitives.concat([sprims, pb.build()])
        return objs, prims

    # ------------------------------------------------------------------ frames
    def frame(self, k: int, *, return_truth: bool = False):
        """Frame ``k`` (0-based); with ``return_truth`` also its :class:`FrameTruth` and the
        raw :class:`~dpocc.sources.sim.lidar.Scan`."""
        if not 0 <= k < self.frames_count:
            raise IndexError(
                f"frame {k} out of range for segment {self.name!r} ({self.frames_count} frames)"
            )
        lid = self.lidar
        t_k = k * FRAME_PERIOD_S
        col_pose = self.ego_state(t_k + lid.col_offset_s)
        fp = self.frame_pose(k)
        objs, prims = self._objects(k, fp, col_pose)
        rng = np.random.default_rng(np.random.SeedSequence([*self.entropy, 99, k]))
        scan = lid.scan(prims, self.city.ground, col_pose, fp, rng)
        counts = np.bincount(scan.hit_obj[scan.hit_obj >= 0], minlength=len(objs))
        inv = np.linalg.inv(fp)
        frame_yaw = math.atan2(fp[1, 0], fp[0, 0])
        sel = []
        for i, o in enumerate(objs):
            cv = inv[:3, :3] @ o[2] + inv[:3, 3]
            if (
                math.hypot(cv[0], cv[1]) <= lid.cfg.label_range_m
                and counts[i] >= lid.cfg.label_min_points
            ):
                sel.append((i, cv))
        n = len(sel)
        boxes = Boxes(
            center=np.array([cv for _, cv in sel]).reshape(n, 3),
            size=np.array([objs[i][3] for i, _ in sel], dtype=float).reshape(n, 3),
            heading=np.array(
                [(objs[i][4] - frame_yaw + np.pi) % (2 * np.pi) - np.pi for i, _ in sel]
            ),
            type=np.array([objs[i][0] for i, _ in sel], dtype=np.int8),
            track_id=np.array([objs[i][1] for i, _ in sel], dtype=str),
        )
        frame = Frame(
            segment=self.name,
            timestamp_micros=int(self.start_time_us + k * 100_000),
            world_from_vehicle=fp,
            calibration=lid.calibration,
            boxes=boxes,
            range_image=scan.range_image,
            range_image_pose=scan.pixel_pose if lid.cfg.rolling_shutter else None,
            points=None,
        )
        if not return_truth:
            return frame
        truth = FrameTruth(
            track_id=boxes.track_id.copy(),
            speed=np.array([objs[i][5] for i, _ in sel]),
            time_s=np.array([objs[i][6] for i, _ in sel]),
            world_center=np.array([objs[i][2] for i, _ in sel]).reshape(n, 3),
            world_heading=np.array([objs[i][4] for i, _ in sel]),
            obj_index=np.array([i for i, _ in sel], dtype=np.int64),
            num_points=counts[[i for i, _ in sel]] if n else np.zeros(0, dtype=np.int64),
        )
        return frame, truth, scan

    def frames(self) -> Iterator[Frame]:
        for k in range(self.frames_count):
            yield self.frame(k)


def _track_id(ag) -> str:
    prefix = {"vehicle": "veh", "cyclist": "cyc", "pedestrian": "ped", "ego": "ego"}[ag.cls]
    return f"{prefix}-{ag.uid:05d}"


class SimSource:
    """Synthetic driving segments (Waymo-like TOP LiDAR frames at 10 Hz).

    Args:
        num_segments: how many segments :meth:`segment_names` lists.
        seed: master seed; segment ``i`` is named ``sim-{seed}-{i:04d}``.
        frames_per_segment: frames per segment.
        scene, lidar, agents: :class:`SceneConfig`, :class:`LidarConfig`,
            :class:`AgentsConfig`, or mappings / DictConfigs of their fields.

    The defaults are :class:`SimConfig`'s.

    The object is small and picklable; ``frames(name)`` is deterministic in ``(seed, name)``
    and works in a fresh process.
    """

    def __init__(
        self,
        num_segments: int = SimConfig.num_segments,
        seed: int = SimConfig.seed,
        frames_per_segment: int = SimConfig.frames_per_segment,
        scene=None,
        lidar=None,
        agents=None,
    ):
        for fname, v, lo in (
            ("num_segments", num_segments, 0),
            ("seed", seed, 0),
            ("frames_per_segment", frames_per_segment, 1),
        ):
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < lo:
                raise ConfigError(f"SimSource.{fname} must be an integer >= {lo}, got {v!r}")
        self.num_segments = int(num_segments)
        self.seed = int(seed)
        self.frames_per_segment = int(frames_per_segment)
        self.scene = coerce(SceneConfig, scene, "scene")
        self.lidar = coerce(LidarConfig, lidar, "lidar")
        self.agents = coerce(AgentsConfig, agents, "agents")

    def __repr__(self) -> str:
        return (
            f"SimSource(num_segments={self.num_segments}, seed={self.seed}, "
            f"frames_per_segment={self.frames_per_segment}, columns={self.lidar.columns})"
        )

    def segment_names(self) -> list[str]:
        return [f"sim-{self.seed}-{i:04d}" for i in range(self.num_segments)]

    def _check(self, name: str) -> None:
        m = _NAME.match(str(name))
        if not m or int(m.group(1)) != self.seed or int(m.group(2)) >= self.num_segments:
            raise KeyError(
                f"unknown segment {name!r}: this SimSource (seed={self.seed}) has "
                f"segments sim-{self.seed}-0000 .. "
                f"sim-{self.seed}-{max(self.num_segments - 1, 0):04d}"
            )

    def segment(self, name: str) -> SimSegment:
        """Simulate the segment ``name`` (city, traffic, scenery); frames are cast lazily."""
        self._check(name)
        return SimSegment(self, name)

    def frames(self, name: str) -> Iterator[Frame]:
        """The frames of segment ``name`` in time order."""
        self._check(name)
        return SimSegment(self, name).frames()
