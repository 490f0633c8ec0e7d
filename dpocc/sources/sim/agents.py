"""Agents: what vehicles, cyclists, pedestrians and the ego are, and their recorded motion.

Every moving agent has one degree of freedom along its :class:`~dpocc.sources.sim.routes.Route`:
arc length ``s`` (m), speed ``v`` (m/s) and, between steps, acceleration ``a`` (m/s^2). The
simulation step is :data:`DT`; global step ``n`` is at time ``(n - warmup_steps) * DT`` s from
the first frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from dpocc.sources.frame import ObjectType
from dpocc.sources.sim.geometry import Pose
from dpocc.sources.sim.routes import Route, ZoneEvent, route_table

__all__ = [
    "DT",
    "EGO_CENTER_OFFSET",
    "EGO_SIZE",
    "LONG_BODIES",
    "PAINTS",
    "TURN_WEIGHTS",
    "VEHICLE_BODIES",
    "Agent",
    "BodyType",
    "BoxSize",
    "Kinematics",
    "TrackPose",
    "TrackState",
    "Trajectory",
    "TrajectoryTable",
]

DT = 0.1
"""Simulation step, s (one LiDAR frame)."""


class BoxSize(NamedTuple):
    """An agent's bounding box, m."""

    length: float
    width: float
    height: float


class BodyType(NamedTuple):
    """A vehicle body: its name, relative frequency and ``(low, high)`` ranges of the box
    dimensions (m) a vehicle of it is drawn from."""

    name: str
    weight: float
    length: tuple[float, float]
    width: tuple[float, float]
    height: tuple[float, float]


EGO_SIZE = BoxSize(5.17, 2.0, 1.77)  # Waymo's vehicles are about this size
EGO_CENTER_OFFSET = 1.786
"""The ego's box centre ahead of its rear axle, m: footprint x in ``[-0.8, 4.371]``."""
VEHICLE_BODIES = (
    BodyType("sedan", 0.50, (4.4, 4.9), (1.75, 1.9), (1.40, 1.50)),
    BodyType("suv", 0.30, (4.6, 5.1), (1.85, 2.0), (1.65, 1.85)),
    BodyType("van", 0.08, (4.9, 5.5), (1.9, 2.05), (1.9, 2.3)),
    BodyType("pickup", 0.05, (5.3, 5.9), (1.95, 2.05), (1.80, 1.95)),
)
LONG_BODIES = (
    BodyType("truck", 0.7, (6.8, 8.8), (2.3, 2.5), (3.0, 3.6)),
    BodyType("bus", 0.3, (11.0, 12.5), (2.5, 2.55), (3.0, 3.3)),
)
PAINTS = (7, 8, 9)
TURN_WEIGHTS = (0.7, 0.15, 0.15)
"""Relative frequency of straight, right and left turns at intersections (all but the ego)."""

_OBJECT_TYPES = {
    "vehicle": ObjectType.VEHICLE,
    "ego": ObjectType.VEHICLE,
    "cyclist": ObjectType.CYCLIST,
    "pedestrian": ObjectType.PEDESTRIAN,
}


@dataclass(frozen=True)
class Kinematics:
    """Bounds and car-following parameters of one agent.

    Attributes:
        v_max: speed limit, m/s.
        a_max: maximum acceleration, m/s^2.
        b_comf: comfortable deceleration (positive), m/s^2.
        b_max: maximum deceleration (positive), m/s^2.
        yaw_max: maximum yaw rate, rad/s.
        a_lat: maximum lateral acceleration, m/s^2.
        headway: desired time gap to the obstacle ahead, s.
        s0: standstill gap, m.
    """

    v_max: float
    a_max: float
    b_comf: float
    b_max: float
    yaw_max: float
    a_lat: float
    headway: float
    s0: float


@dataclass(eq=False, kw_only=True)
class Agent:
    """One simulated agent; a static one (``route is None``) stands at ``static_pose``.

    Attributes:
        uid: unique id within the segment (spawn order).
        cls: ``"vehicle"``, ``"cyclist"``, ``"pedestrian"`` or ``"ego"``.
        body: body name (``VEHICLE_BODIES`` / ``LONG_BODIES`` names, ``"bicycle"``,
            ``"person"``, ``"ego"``).
        size: bounding box, m.
        paint: material index of the body paint.
        kin: kinematics.
        speed_factor: vehicles and ego: desired speed / street limit (the ego's is redrawn
            while it drives); walkers and cyclists: desired speed, m/s.
        rng: the agent's own generator (turns, pauses, the ego's speed changes).
        route: the route it follows, or None.
        static_pose: where a static agent stands (None for those with a route).
        turn_weights: relative frequency of straight, right and left turns.
        spawn_step: global step at which it appeared.
        s, v: current arc length (m) and speed (m/s).
        hist_s, hist_v: ``s`` and ``v`` at every step since ``spawn_step``.
        grants: zone events it holds reservations for.
        pause_until: a walker's current pause ends at this time, s.
        next_change: the ego redraws its desired speed at this time, s.
        stop_until: the ego's current stop ends at this time, s.
    """

    uid: int
    cls: str
    body: str
    size: BoxSize
    paint: int
    kin: Kinematics
    speed_factor: float
    rng: np.random.Generator
    route: Route | None
    static_pose: Pose | None = None
    turn_weights: tuple[float, float, float] = TURN_WEIGHTS
    spawn_step: int = 0
    s: float = 0.0
    v: float = 0.0
    hist_s: list[float] = field(default_factory=list)
    hist_v: list[float] = field(default_factory=list)
    grants: list[ZoneEvent] = field(default_factory=list)
    pause_until: float = -math.inf
    next_change: float = -math.inf
    stop_until: float = -math.inf

    @property
    def object_type(self) -> int:
        return _OBJECT_TYPES[self.cls]

    @property
    def hl(self) -> float:
        """Half length, m."""
        return self.size.length / 2

    @property
    def hw(self) -> float:
        """Half width, m."""
        return self.size.width / 2

    def xy(self) -> tuple[float, float]:
        """Current world position of the box centre, m."""
        if self.route is None:
            return self.static_pose.x, self.static_pose.y
        x, y, _ = self.route.pose(self.s)
        return float(x), float(y)


class TrackState(NamedTuple):
    """:meth:`Trajectory.state_at`'s result, each field shaped like the steps asked for.

    Attributes:
        present: bool, the agent exists at that time.
        s: arc length, m.
        v: speed, m/s.
    """

    present: np.ndarray
    s: np.ndarray
    v: np.ndarray


class TrackPose(NamedTuple):
    """:meth:`Trajectory.pose_at`'s result, each field shaped like the steps asked for.

    Attributes:
        present: bool, the agent exists at that time.
        x, y: box centre in the world frame, m.
        heading: rad, counter-clockwise from +x.
    """

    present: np.ndarray
    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray


@dataclass
class Trajectory:
    """The recorded motion of one agent (or the ego) over the simulated steps.

    Attributes:
        agent: the agent (route, size, class).
        steps: ``(n,)`` int global step indices at which the agent exists (contiguous).
        s: ``(n,)`` arc length at those steps, m.
        v: ``(n,)`` speed, m/s.
        a: ``(n,)`` acceleration applied from each step to the next, m/s^2 (last: 0).
    """

    agent: Agent
    steps: np.ndarray
    s: np.ndarray
    v: np.ndarray
    a: np.ndarray

    def state_at(self, step_f: np.ndarray | float) -> TrackState:
        """The state at fractional global step(s) ``step_f`` (constant acceleration within a
        step)."""
        step_f = np.asarray(step_f, dtype=np.float64)
        k = np.floor(step_f).astype(np.int64)
        tau = (step_f - k) * DT
        i = k - int(self.steps[0])
        present = (i >= 0) & (i < len(self.steps) - 1) | (i == len(self.steps) - 1) & (tau == 0)
        ic = np.clip(i, 0, len(self.steps) - 1)
        s = self.s[ic] + self.v[ic] * tau + 0.5 * self.a[ic] * tau**2
        v = self.v[ic] + self.a[ic] * tau
        return TrackState(present, s, v)

    def pose_at(self, step_f: np.ndarray | float) -> TrackPose:
        """The box-centre pose at fractional global step(s) ``step_f``."""
        present, s, _ = self.state_at(step_f)
        ag = self.agent
        if ag.route is None:
            x, y, h = ag.static_pose
            shape = np.shape(s)
            return TrackPose(present, np.full(shape, x), np.full(shape, y), np.full(shape, h))
        x, y, h = ag.route.pose(s)
        return TrackPose(present, x, y, h)


class TrajectoryTable:
    """Many trajectories' :meth:`~Trajectory.state_at` and :meth:`~Trajectory.pose_at` at once.

    Row ``r`` is ``trajectories[r]``; each row is asked at its own fractional global step, and
    the results are bit for bit those of the row's own method called with that step as a
    scalar (a scalar ``tau ** 2`` is libm's ``pow``, which differs from ``tau * tau`` in the
    last bit for about 0.1 % of values, so it is kept).

    Args:
        trajectories: the trajectories, fixed from now on.
    """

    def __init__(self, trajectories: list[Trajectory]):
        self.trajectories = trajectories
        lens = np.array([len(tr.steps) for tr in trajectories], dtype=np.int64)
        self.count = lens
        self.start = np.cumsum(lens) - lens
        self.first = np.array([int(tr.steps[0]) for tr in trajectories], dtype=np.int64)
        self.s, self.v, self.a = (
            np.concatenate([getattr(tr, f) for tr in trajectories] or [np.zeros(0)])
            for f in ("s", "v", "a")
        )
        self.routed = np.array([tr.agent.route is not None for tr in trajectories], dtype=bool)
        self.route_row = np.cumsum(self.routed) - 1  # row in the route table
        self._routes = route_table(
            [tr.agent.route for tr in trajectories if tr.agent.route is not None]
        )
        static = [
            (0.0, 0.0, 0.0) if tr.agent.route is not None else tr.agent.static_pose
            for tr in trajectories
        ]
        self.static = np.array(static, dtype=np.float64).reshape(-1, 3)  # x, y, heading

    def state_at(self, rows: np.ndarray, step_f: np.ndarray) -> TrackState:
        """The states of trajectories ``rows`` (``(n,)`` int) at fractional global steps
        ``step_f`` (``(n,)``)."""
        rows = np.asarray(rows, dtype=np.int64)
        step_f = np.asarray(step_f, dtype=np.float64)
        k = np.floor(step_f).astype(np.int64)
        tau = (step_f - k) * DT
        i = k - self.first[rows]
        n = self.count[rows]
        present = (i >= 0) & (i < n - 1) | (i == n - 1) & (tau == 0)
        ic = self.start[rows] + np.clip(i, 0, n - 1)
        tau2 = np.array([math.pow(x, 2.0) for x in tau.tolist()], dtype=np.float64)
        s = self.s[ic] + self.v[ic] * tau + 0.5 * self.a[ic] * tau2
        v = self.v[ic] + self.a[ic] * tau
        return TrackState(present, s, v)

    def pose_at(self, rows: np.ndarray, step_f: np.ndarray) -> TrackPose:
        """The box-centre poses of trajectories ``rows`` (``(n,)`` int) at fractional global
        steps ``step_f`` (``(n,)``)."""
        rows = np.asarray(rows, dtype=np.int64)
        present, s, _ = self.state_at(rows, step_f)
        x, y, h = (self.static[rows, k].copy() for k in range(3))
        on = self.routed[rows]
        if on.any():
            x[on], y[on], h[on] = self._routes.interp(
                self.route_row[rows[on]], s[on], "x", "y", "h"
            )
        return TrackPose(present, x, y, h)
