"""Traffic: vehicles, cyclists, pedestrians and the ego on the city's lanes and sidewalks.

Every agent follows a *route*, a sampled centre path built lazily piece by piece (lane ->
intersection movement -> lane ..., or sidewalk -> corner square -> crosswalk -> ...), and moves
along it with one degree of freedom: arc length ``s``, speed ``v``, acceleration ``a``.

* Longitudinal control is the intelligent driver model (IDM) against the nearest obstacle in
  the agent's corridor (any agent whose footprint the front of the agent would touch along
  its path), stop lines of zones it holds no reservation for, and a curve speed limit
  ``min(sqrt(a_lat / kappa), yaw_max / kappa)`` looked ahead with the planning deceleration.
  Accelerations are clipped to ``[-max_decel, max_accel]`` and speeds to ``[0, max_speed]``.
* Crossing conflicts are resolved by zones (``world.Zone``): before entering an intersection
  or a corner square an agent must hold a reservation for its movement (and, for a
  pedestrian crossing, for the whole square -> crosswalk -> square chain, so it never waits in
  the road). A reservation is granted only when the signal allows the movement, no holder of
  a geometrically conflicting movement remains, no earlier request of a conflicting movement
  waits, and (vehicles) there is room behind the exit.
* Agents live within ``active_radius_m`` of the ego; new ones appear at least
  ``spawn_min_radius_m`` away, so nothing pops in or out within LiDAR range.

Time ``t`` is seconds from the first frame (warm-up steps have ``t < 0``); the step is 0.1 s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from dpocc.sources.frame import ObjectType
from dpocc.sources.sim.config import AgentsConfig
from dpocc.sources.sim.geometry import path_curvature, straight
from dpocc.sources.sim.world import City, Street

__all__ = ["EGO_CENTER_OFFSET", "EGO_SIZE", "Agent", "Trajectory", "simulate_traffic"]

DT = 0.1
EGO_SIZE = (5.17, 2.0, 1.77)  # length, width, height (Waymo's vehicles are about this size)
EGO_CENTER_OFFSET = 1.786  # box centre ahead of the rear axle: footprint x in [-0.8, 4.371]
K_PROBES = 32
VEHICLE_BODIES = (
    # body, weight, length, width, height ranges
    ("sedan", 0.50, (4.4, 4.9), (1.75, 1.9), (1.40, 1.50)),
    ("suv", 0.30, (4.6, 5.1), (1.85, 2.0), (1.65, 1.85)),
    ("van", 0.08, (4.9, 5.5), (1.9, 2.05), (1.9, 2.3)),
    ("pickup", 0.05, (5.3, 5.9), (1.95, 2.05), (1.80, 1.95)),
)
LONG_BODIES = (
    ("truck", 0.7, (6.8, 8.8), (2.3, 2.5), (3.0, 3.6)),
    ("bus", 0.3, (11.0, 12.5), (2.5, 2.55), (3.0, 3.3)),
)
PAINTS = (7, 8, 9)


@dataclass
class Kinematics:
    v_max: float
    a_max: float
    b_comf: float
    b_max: float
    yaw_max: float
    a_lat: float
    headway: float
    s0: float


@dataclass
class Agent:
    """One simulated agent (static ones have ``route is None``)."""

    uid: int
    cls: str  # "vehicle", "cyclist", "pedestrian", "ego"
    body: str
    size: tuple[float, float, float]  # length, width, height
    paint: int
    kin: Kinematics
    speed_factor: float  # vehicles/ego: x street limit; peds/cyclists: absolute speed
    route: Route | None
    s: float = 0.0
    v: float = 0.0
    static_pose: tuple[float, float, float] | None = None  # x, y, heading (route is None)
    spawn_step: int = 0
    end_step: int | None = None
    hist_s: list = field(default_factory=list)
    hist_v: list = field(default_factory=list)
    grants: list = field(default_factory=list)  # ZoneEvent currently reserved
    pause_until: float = -math.inf
    next_change: float = -math.inf
    stop_until: float = -math.inf
    rng: np.random.Generator | None = None

    @property
    def object_type(self) -> int:
        return {
            "vehicle": ObjectType.VEHICLE,
            "ego": ObjectType.VEHICLE,
            "cyclist": ObjectType.CYCLIST,
            "pedestrian": ObjectType.PEDESTRIAN,
        }[self.cls]

    @property
    def hl(self) -> float:
        return self.size[0] / 2

    @property
    def hw(self) -> float:
        return self.size[1] / 2


@dataclass
class ZoneEvent:
    """A chain of zone movements that must be reserved together before ``s_entry``."""

    s_entry: float
    chain: list  # [(zone, movement key, s_exit)]
    crossing: bool = False  # contains a signalised crosswalk
    length: float = 0.0


class Route:
    """A growing sampled centre path with per-sample speed limits and zone events."""

    def __init__(self, ds: float):
        self.ds = ds
        self._pts: list[np.ndarray] = []
        self._vst: list[np.ndarray] = []
        self.events: list[ZoneEvent] = []
        self.x = self.y = self.h = self.s = self.vlim = self.vstreet = np.zeros(0)
        self.cursor = None
        self.done = False

    @property
    def length(self) -> float:
        return float(self.s[-1]) if len(self.s) else 0.0

    def append(self, pts: np.ndarray, vstreet: float):
        if self._pts and np.allclose(self._pts[-1][-1], pts[0]):
            pts = pts[1:]
        if len(pts) == 0:
            return
        self._pts.append(pts)
        self._vst.append(np.full(len(pts), vstreet))

    def finalize(self, kin: Kinematics):
        pts = np.concatenate(self._pts)
        self._pts = [pts]
        vst = np.concatenate(self._vst)
        self._vst = [vst]
        s, h, k = path_curvature(pts)
        # curvature smoothed over +-1 sample, then the turn speed limit
        if len(k) > 2:
            k = np.maximum(k, np.maximum(np.roll(k, 1), np.roll(k, -1)))
        with np.errstate(divide="ignore"):
            vl = np.minimum(
                np.sqrt(kin.a_lat / np.maximum(k, 1e-9)), kin.yaw_max / np.maximum(k, 1e-9) * 0.97
            )
        self.x, self.y, self.h, self.s = pts[:, 0], pts[:, 1], h, s
        self.vlim = np.minimum(vl, kin.v_max)
        self.vstreet = vst

    def pose(self, s):
        """``(x, y, heading)`` at arc length(s) ``s``."""
        return (
            np.interp(s, self.s, self.x),
            np.interp(s, self.s, self.y),
            np.interp(s, self.s, self.h),
        )

    def current_length(self) -> float:
        return float(sum(len(p) for p in self._pts))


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

    def state_at(self, step_f: np.ndarray | float):
        """``(present, s, v)`` at fractional global step(s) ``step_f`` (constant acceleration
        within a step)."""
        step_f = np.asarray(step_f, dtype=np.float64)
        k = np.floor(step_f).astype(np.int64)
        tau = (step_f - k) * DT
        i = k - int(self.steps[0])
        present = (i >= 0) & (i < len(self.steps) - 1) | (i == len(self.steps) - 1) & (tau == 0)
        ic = np.clip(i, 0, len(self.steps) - 1)
        s = self.s[ic] + self.v[ic] * tau + 0.5 * self.a[ic] * tau**2
        v = self.v[ic] + self.a[ic] * tau
        return present, s, v

    def pose_at(self, step_f):
        """``(present, x, y, heading)`` at fractional global step(s)."""
        present, s, _ = self.state_at(step_f)
        ag = self.agent
        if ag.route is None:
            x, y, h = ag.static_pose
            shape = np.shape(s)
            return present, np.full(shape, x), np.full(shape, y), np.full(shape, h)
        x, y, h = ag.route.pose(s)
        return present, x, y, h


# ---------------------------------------------------------------------------------------------
# route planning


def _lane_state(street: Street, sigma: int, k: int, u: float):
    return ("lane", street.axis, street.index, sigma, k, u)


class Planner:
    """Extends routes through the city."""

    def __init__(self, city: City):
        self.city = city

    def extend(self, ag: Agent, until: float) -> None:
        r = ag.route
        changed = False
        while not r.done and r.current_length() * r.ds < until + 5 and self._piece(ag):
            changed = True
        if changed or len(r.s) == 0:
            r.finalize(ag.kin)

    def _piece(self, ag: Agent) -> bool:
        r = ag.route
        cur = r.cursor
        if cur is None:
            r.done = True
            return False
        if cur[0] == "lane":
            return self._lane_piece(ag, cur)
        return self._walk_piece(ag, cur)

    def _length_so_far(self, r: Route) -> float:
        pts = np.concatenate(r._pts) if r._pts else np.zeros((0, 2))
        if len(pts) < 2:
            return 0.0
        return float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))

    def _lane_piece(self, ag: Agent, cur) -> bool:
        city, r = self.city, ag.route
        _, axis, idx, sigma, k, u = cur
        st = city.streets[axis][idx]
        ci = city.next_cross(st, u, sigma, strict=2.0)
        if ci is None:
            r.done = True
            return False
        i, j = (ci, idx) if axis == 0 else (idx, ci)
        inter = city.intersection(i, j)
        stop_u, _ = inter.approach(axis, sigma)
        lane_pts = straight(
            st.point(u, st.lane_v(sigma, k)), st.point(stop_u, st.lane_v(sigma, k)), r.ds
        )
        r.append(lane_pts, st.speed_limit)
        s_entry = self._length_so_far(r)
        turns = inter.turns_from(axis, k)
        rng = ag.rng
        if ag.cls == "vehicle" and ag.body in ("truck", "bus"):
            turns = ["S"]
        elif ag.cls == "cyclist":
            turns = [t for t in turns if t != "L"]
        if ag.cls == "ego":
            wts = dict(zip("SRL", ag.turn_weights, strict=True))  # type: ignore[attr-defined]
        else:
            wts = {"S": 0.7, "R": 0.15, "L": 0.15}
        p = np.array([wts[t] for t in turns], dtype=float)
        if p.sum() <= 0:
            p = np.ones(len(turns))
        turn = turns[int(rng.choice(len(turns), p=p / p.sum()))]
        key = ("v", axis, sigma, k, turn)
        mv = inter.movements[key]
        r.append(mv.path, min(st.speed_limit, inter.street(1 - axis).speed_limit))
        s_exit = self._length_so_far(r)
        r.events.append(ZoneEvent(s_entry, [(inter, key, s_exit)], False, s_exit - s_entry))
        a2, s2, k2 = inter.exit_of(axis, sigma, k, turn)
        st2 = inter.street(a2)
        if turn == "S":
            u2 = inter.approach(axis, sigma)[1]
        else:
            u2 = st.pos + s2 * (st.hw + st.sw + 0.5)
        r.cursor = _lane_state(st2, s2, k2, u2)
        return True

    def _walk_piece(self, ag: Agent, cur) -> bool:
        city, r, rng = self.city, ag.route, ag.rng
        _, axis, idx, q, sigma, u = cur
        st = city.streets[axis][idx]
        ci = city.next_cross(st, u, sigma, strict=1.0)
        if ci is None:
            r.done = True
            return False
        cross = city.streets[1 - axis][ci]
        lat = st.walk_lateral(q, sigma)
        entry_u = cross.pos - sigma * (cross.hw + cross.sw)
        if axis == 0:
            i, j, qx, qy = ci, idx, -sigma, q
            p0, p1 = (u, lat), (entry_u, lat)
            h_in = 0 if sigma > 0 else 2
        else:
            i, j, qx, qy = idx, ci, q, -sigma
            p0, p1 = (lat, u), (lat, entry_u)
            h_in = 1 if sigma > 0 else 3
        r.append(straight(p0, p1, r.ds), 0.0)
        s_entry = self._length_so_far(r)
        inter = city.intersection(i, j)
        sq = city.square(i, j, qx, qy)
        opts = [h_in, (h_in + 1) % 4, (h_in + 3) % 4]
        wts = [0.5, 0.25, 0.25]
        ok = [
            (h, w)
            for h, w in zip(opts, wts, strict=True)
            if not sq.leads_to_crosswalk(h) or inter.ped
        ]
        h_out = ok[
            int(rng.choice(len(ok), p=np.array([w for _, w in ok]) / sum(w for _, w in ok)))
        ][0]
        chain = []
        r.append(sq.movements[("q", h_in, h_out)].path, 0.0)
        chain.append((sq, ("q", h_in, h_out), self._length_so_far(r)))
        crossing = False
        if sq.leads_to_crosswalk(h_out):
            crossing = True
            ux, uy = (1, 0, -1, 0)[h_out], (0, 1, 0, -1)[h_out]
            if ux != 0:
                key = ("c", 1, qy, ux)
                far = city.square(i, j, -qx, qy)
            else:
                key = ("c", 0, qx, uy)
                far = city.square(i, j, qx, -qy)
            r.append(inter.crosswalk_path(*key[1:]), 0.0)
            chain.append((inter, key, self._length_so_far(r)))
            h2 = h_out
            opts2 = [h for h in (h2, (h2 + 1) % 4, (h2 + 3) % 4) if not far.leads_to_crosswalk(h)]
            h3 = opts2[int(rng.integers(len(opts2)))]
            r.append(far.movements[("q", h2, h3)].path, 0.0)
            chain.append((far, ("q", h2, h3), self._length_so_far(r)))
            last, h_fin = far, h3
        else:
            last, h_fin = sq, h_out
        ev = ZoneEvent(s_entry, chain, crossing, chain[-1][2] - s_entry)
        r.events.append(ev)
        exit_pt = last.exit_point(h_fin)
        if h_fin in (0, 2):
            r.cursor = (
                "walk",
                0,
                last.sy.index,
                last.qy,
                1 if h_fin == 0 else -1,
                float(exit_pt[0]),
            )
        else:
            r.cursor = (
                "walk",
                1,
                last.sx.index,
                last.qx,
                1 if h_fin == 1 else -1,
                float(exit_pt[1]),
            )
        return True


# ---------------------------------------------------------------------------------------------
# the simulation


class TrafficSim:
    """Steps all agents; see the module docstring."""

    def __init__(
        self, city: City, cfg: AgentsConfig, entropy: tuple, n_steps: int, warmup_steps: int
    ):
        self.city, self.cfg = city, cfg
        self.rng = np.random.default_rng(np.random.SeedSequence([*entropy, 2]))
        self.planner = Planner(city)
        self.agents: list[Agent] = []
        self.active: list[Agent] = []
        self.n_steps, self.warmup_steps = n_steps, warmup_steps
        self.next_uid = 0
        r = self.rng
        self.density = {
            "vehicle": float(r.uniform(*cfg.vehicle_density_per_km)),
            "pedestrian": float(r.uniform(*cfg.pedestrian_density_per_km)),
            "cyclist": float(r.uniform(*cfg.cyclist_density_per_km)),
        }
        self.step_idx = 0

    # ---------------------------------------------------------------- agents
    def _kin(self, cls: str) -> Kinematics:
        c = {
            "vehicle": self.cfg.vehicle,
            "cyclist": self.cfg.cyclist,
            "pedestrian": self.cfg.pedestrian,
        }[cls]
        return Kinematics(
            c.max_speed,
            c.max_accel,
            c.comfortable_decel,
            c.max_decel,
            c.max_yaw_rate,
            c.max_lateral_accel,
            float(self.rng.uniform(*c.time_headway_s)),
            c.min_gap,
        )

    def _new_agent(self, cls: str, ds: float) -> Agent:
        rng = self.rng
        uid = self.next_uid
        self.next_uid += 1
        kin = self._kin("vehicle" if cls == "ego" else cls)
        sub = np.random.default_rng(rng.integers(2**63))
        if cls == "vehicle":
            table = (
                LONG_BODIES
                if rng.random() < self.cfg.vehicle.long_vehicle_fraction
                else VEHICLE_BODIES
            )
            wts = np.array([b[1] for b in table])
            body = table[int(rng.choice(len(table), p=wts / wts.sum()))]
            size = tuple(float(rng.uniform(*rng_)) for rng_ in body[2:])
            name = body[0]
            factor = float(rng.uniform(*self.cfg.vehicle.speed_factor))
        elif cls == "cyclist":
            name, size = (
                "bicycle",
                (
                    float(rng.uniform(1.6, 1.9)),
                    float(rng.uniform(0.6, 0.8)),
                    float(rng.uniform(1.6, 1.85)),
                ),
            )
            factor = float(rng.uniform(*self.cfg.cyclist.speed))
        elif cls == "pedestrian":
            w = float(rng.uniform(0.5, 0.9))
            name, size = "person", (float(rng.uniform(0.5, 0.9)), w, float(rng.uniform(1.5, 1.9)))
            factor = float(rng.uniform(*self.cfg.pedestrian.speed))
        else:
            e = self.cfg.ego
            kin = Kinematics(
                self.cfg.vehicle.max_speed,
                e.max_accel,
                e.comfortable_decel,
                e.max_decel,
                self.cfg.vehicle.max_yaw_rate,
                self.cfg.vehicle.max_lateral_accel,
                float(rng.uniform(*e.time_headway_s)),
                e.min_gap,
            )
            name, size, factor = "ego", EGO_SIZE, float(rng.uniform(*e.speed_factor))
        ag = Agent(
            uid,
            cls,
            name,
            size,
            int(rng.choice(PAINTS)),
            kin,
            factor,
            Route(ds) if ds > 0 else None,
            rng=sub,
        )
        if cls == "ego":
            ag.turn_weights = self.cfg.ego.turn_weights  # type: ignore[attr-defined]
        return ag

    def _register(self, ag: Agent, s0: float, v0: float):
        ag.s, ag.v = s0, v0
        ag.spawn_step = self.step_idx
        if ag.route is not None:
            self.planner.extend(ag, s0 + 120.0)
        self.agents.append(ag)
        self.active.append(ag)

    def _ego_xy(self) -> np.ndarray:
        return np.array(self._xy(self.ego))

    def _xy(self, ag: Agent):
        if ag.route is None:
            return ag.static_pose[0], ag.static_pose[1]
        x, y, _ = ag.route.pose(ag.s)
        return float(x), float(y)

    # ---------------------------------------------------------------- spawning
    def _streets_near(self, center, radius):
        out = []
        for axis in (0, 1):
            for st in self.city.streets[axis]:
                lat = center[1] if axis == 0 else center[0]
                along = center[0] if axis == 0 else center[1]
                dlat = abs(lat - st.pos)
                if dlat < radius:
                    half = math.sqrt(radius * radius - dlat * dlat)
                    out.append((st, along - half, along + half))
        return out

    def _free(self, p, min_dist: float, positions: np.ndarray) -> bool:
        if len(positions) == 0:
            return True
        return bool(np.min(np.hypot(positions[:, 0] - p[0], positions[:, 1] - p[1])) >= min_dist)

    def _near_zone(self, st: Street, u: float, pad: float) -> bool:
        for c in self.city.streets[1 - st.axis]:
            if abs(u - c.pos) < c.hw + c.sw + pad:
                return True
        return False

    def _try_spawn(
        self, cls: str, center, r_min: float, r_max: float, positions, initial: bool
    ) -> bool:
        rng = self.rng
        veh_mask = np.array([a.cls != "pedestrian" for a in self.active], dtype=bool)
        near = self._streets_near(center, r_max)
        if not near:
            return False
        st, u_lo, u_hi = near[int(rng.integers(len(near)))]
        u = float(rng.uniform(u_lo, u_hi))
        sigma = 1 if rng.random() < 0.5 else -1
        if cls in ("vehicle", "cyclist"):
            k = int(rng.integers(st.lanes)) if cls == "vehicle" else st.lanes - 1
            p = st.point(u, st.lane_v(sigma, k))
            d = float(np.hypot(p[0] - center[0], p[1] - center[1]))
            if d < r_min or d > r_max:
                return False
            if self._near_zone(st, u, 6.0 if initial else 12.0):
                return False
            clear = 9.0 if initial else 25.0
            if not self._free(p, clear, positions[veh_mask] if len(positions) else positions):
                return False
            ag = self._new_agent(cls, 0.5)
            ag.route.cursor = _lane_state(st, sigma, k, u)
            v_des = ag.speed_factor * (st.speed_limit if cls == "vehicle" else 1.0)
            v0 = float(min(v_des, ag.kin.v_max)) * float(rng.uniform(0.4, 1.0))
            self._register(ag, 0.0, v0)
            return True
        # pedestrians
        q = 1 if rng.random() < 0.5 else -1
        standing = rng.random() < self.cfg.pedestrian.standing_fraction
        if standing:
            lat = st.side_lateral(q, st.sw - 0.35 - 0.3)
        else:
            lat = st.walk_lateral(q, sigma)
        p = (u, lat) if st.axis == 0 else (lat, u)
        d = float(np.hypot(p[0] - center[0], p[1] - center[1]))
        if d < r_min or d > r_max or self._near_zone(st, u, 2.5):
            return False
        if not self._free(p, 1.3, positions[~veh_mask] if len(positions) else positions):
            return False
        if standing:
            ag = self._new_agent("pedestrian", 0.0)
            h = float(rng.uniform(-np.pi, np.pi))
            ag.static_pose = (float(p[0]), float(p[1]), h)
            self._register(ag, 0.0, 0.0)
            return True
        ag = self._new_agent("pedestrian", 0.1)
        ag.route.cursor = ("walk", st.axis, st.index, q, sigma, u)
        self._register(ag, 0.0, float(ag.speed_factor * rng.uniform(0.5, 1.0)))
        return True

    def _targets(self, center) -> dict[str, int]:
        near = self._streets_near(center, self.cfg.active_radius_m)
        lane_km = sum(2 * st.lanes * (hi - lo) for st, lo, hi in near) / 1000.0
        street_km = sum(2 * (hi - lo) for st, lo, hi in near) / 1000.0
        return {
            "vehicle": round(self.density["vehicle"] * lane_km),
            "pedestrian": round(self.density["pedestrian"] * street_km),
            "cyclist": round(self.density["cyclist"] * street_km / 2),
        }

    # ---------------------------------------------------------------- setup
    def setup(self):
        city, cfg, rng = self.city, self.cfg, self.rng
        ego = self._new_agent("ego", 0.5)
        st = city.streets[0][[s.pos for s in city.streets[0]].index(0.0)]
        stationary = rng.random() < cfg.ego.stationary_prob and st.parking
        if stationary:
            ego.route = None
            y = st.point(0.0, st.parking_v(-1))[1]
            ego.static_pose = (EGO_CENTER_OFFSET, float(y), 0.0)
        else:
            k = int(rng.integers(st.lanes))
            ego.route.cursor = _lane_state(st, 1, k, 0.0)
        self.ego = ego
        self._register(
            ego,
            EGO_CENTER_OFFSET if not stationary else 0.0,
            0.0 if stationary else float(rng.uniform(0.0, 1.0)) * 8.0,
        )
        self.ego_stationary = stationary
        center = self._ego_xy()
        tg = self._targets(center)
        self.target = tg
        for cls in ("vehicle", "cyclist", "pedestrian"):
            n_ok, tries = 0, 0
            while n_ok < tg[cls] and tries < tg[cls] * 6 + 10:
                tries += 1
                pos = np.array([self._xy(a) for a in self.active])
                if self._try_spawn(cls, center, 0.0, cfg.active_radius_m, pos, initial=True):
                    n_ok += 1
        self._clamp_initial_speeds()

    def _clamp_initial_speeds(self):
        gaps, _, _ = self._perceive(self.active)
        for ag, g in zip(self.active, gaps, strict=True):
            if ag.route is None:
                continue
            ag.v = float(min(ag.v, math.sqrt(2 * ag.kin.b_comf * max(g - ag.kin.s0, 0.0))))
            ev = self._next_event(ag)
            if ev is not None:
                d = ev.s_entry - (ag.s + ag.hl)
                ag.v = float(min(ag.v, math.sqrt(2 * ag.kin.b_comf * max(d - 1.0, 0.0))))

    # ---------------------------------------------------------------- perception
    def _perceive(self, agents):
        """Nearest corridor obstacle per agent: ``(gap, leader speed, leader index)``."""
        n = len(agents)
        cx = np.empty(n)
        cy = np.empty(n)
        hd = np.empty(n)
        hl = np.array([a.hl for a in agents])
        hw = np.array([a.hw for a in agents])
        v = np.array([a.v for a in agents])
        reach = np.zeros(n)
        probes = np.zeros((n, K_PROBES, 2))
        offs = np.zeros((n, K_PROBES))
        has_route = np.zeros(n, dtype=bool)
        for i, a in enumerate(agents):
            if a.route is None:
                cx[i], cy[i], hd[i] = a.static_pose
                continue
            x, y, h = a.route.pose(a.s)
            cx[i], cy[i], hd[i] = x, y, h
            if a.cls == "pedestrian":
                d = 3.0
            else:
                d = min(60.0, max(15.0, a.v * a.v / (2 * a.kin.b_comf) + a.v * 2.5 + 10.0))
            front = a.s + a.hl - a.hw
            o = np.linspace(0.0, d, K_PROBES)
            sp = np.minimum(front + o, a.route.length)
            px, py, _ = a.route.pose(sp)
            probes[i, :, 0], probes[i, :, 1] = px, py
            offs[i] = o
            reach[i] = d
            has_route[i] = True
        gap = np.full(n, np.inf)
        lead_v = np.zeros(n)
        lead = np.full(n, -1)
        if n < 2:
            return gap, lead_v, lead
        rad = np.hypot(hl, hw)
        dd = np.hypot(cx[:, None] - cx[None, :], cy[:, None] - cy[None, :])
        cand = (dd < (reach + hl + hw + 1.0)[:, None] + rad[None, :]) & has_route[:, None]
        np.fill_diagonal(cand, False)
        ii, jj = np.nonzero(cand)
        if len(ii) == 0:
            return gap, lead_v, lead
        cls_ped = np.array([a.cls == "pedestrian" for a in agents])
        margin = np.where(cls_ped[ii] & cls_ped[jj], 0.12, 0.3)
        px = probes[ii, :, 0] - cx[jj][:, None]
        py = probes[ii, :, 1] - cy[jj][:, None]
        c, s = np.cos(hd[jj])[:, None], np.sin(hd[jj])[:, None]
        lx = c * px + s * py
        ly = -s * px + c * py
        inf_r = (hw[ii] + margin)[:, None]
        inside = (np.abs(lx) < hl[jj][:, None] + inf_r) & (np.abs(ly) < hw[jj][:, None] + inf_r)
        anyin = inside.any(axis=1)
        first = np.argmax(inside, axis=1)
        step = offs[ii, 1] - offs[ii, 0]
        g = np.where(anyin, offs[ii, first] - step, np.inf)
        g = np.maximum(g, 0.0)
        vj = np.array([a.v for a in agents])[jj]
        vproj = np.maximum(vj * np.cos(hd[jj] - hd[ii]), 0.0)
        order = np.lexsort((g, ii))
        ii_s, g_s = ii[order], g[order]
        firsts = np.r_[True, ii_s[1:] != ii_s[:-1]]
        sel = order[firsts]
        gap[ii[sel]] = g[sel]
        lead_v[ii[sel]] = vproj[sel]
        lead[ii[sel]] = jj[sel]
        del v, g_s
        return gap, lead_v, lead

    # ---------------------------------------------------------------- zones
    def _next_event(self, ag: Agent):
        granted = {id(e) for e in ag.grants}
        for ev in ag.route.events:
            if ev.s_entry >= ag.s + ag.hl - 0.5 and id(ev) not in granted:
                return ev
        return None

    def _release(self, ag: Agent, everything: bool = False):
        keep = []
        for ev in ag.grants:
            alive = False
            for zone, _, s_exit in ev.chain:
                if ag.uid in zone.holders and (everything or ag.s - ag.hl > s_exit + 0.2):
                    del zone.holders[ag.uid]
                elif ag.uid in zone.holders:
                    alive = True
            if alive:
                keep.append(ev)
        ag.grants = keep
        if everything and ag.route is not None:
            for ev in ag.route.events:
                for zone, _, _ in ev.chain:
                    zone.pending.pop(ag.uid, None)

    def _t_clear(self, ag: Agent, dist: float) -> float:
        a, v = ag.kin.a_max, max(ag.v, 0.0)
        vcap = max(v, 8.0 if ag.cls != "pedestrian" else ag.speed_factor)
        t_acc = (vcap - v) / a
        d_acc = 0.5 * (v + vcap) * t_acc
        if dist <= d_acc:
            return (-v + math.sqrt(v * v + 2 * a * dist)) / a
        return t_acc + (dist - d_acc) / vcap

    def _try_grant(self, ag: Agent, ev: ZoneEvent, t: float, gap: float, lead_speed: float):
        d_entry = ev.s_entry - (ag.s + ag.hl)
        signal_ok = True
        for zone, key, _ in ev.chain:
            if not zone.allowed(key, t):
                signal_ok = False
                break
        if ag.cls == "pedestrian":
            if signal_ok and ev.crossing:
                prev_exit = ev.s_entry
                for zone, key, s_exit in ev.chain:
                    if zone.key[0] == "I":
                        # walkers start while at least 60 % of the crossing fits in the green
                        # and the clearance (drivers wait for stragglers: zones conflict)
                        need = 0.6 * (s_exit - prev_exit) / max(ag.speed_factor, 1.2)
                        if zone.green_left(key, t) + zone.clearance(key) < need:
                            signal_ok = False
                    prev_exit = s_exit
        else:
            zone, key, s_exit = ev.chain[0]
            stop_d = ag.v * ag.v / (2 * ag.kin.b_comf)
            dilemma = stop_d > d_entry + 0.5 and zone.recently_green(key, t)
            if signal_ok:
                need = self._t_clear(ag, s_exit - (ag.s + ag.hl) + ag.size[0])
                if zone.green_left(key, t) + zone.clearance(key) < need and not dilemma:
                    signal_ok = False
            elif dilemma:
                signal_ok = True
        # register / refresh the pending request
        for zone, key, _ in ev.chain:
            first_t = zone.pending[ag.uid][0] if ag.uid in zone.pending else t
            zone.pending[ag.uid] = (first_t, key, signal_ok, t)
        if not signal_ok:
            return False
        t_req = ev.chain[0][0].pending[ag.uid][0]
        for zone, key, _ in ev.chain:
            for h_uid, h_key in zone.holders.items():
                if h_uid != ag.uid and zone.conflict(key, h_key):
                    return False
            for p_uid, (p_t, p_key, p_ok, p_last) in zone.pending.items():
                if (
                    p_uid != ag.uid
                    and p_ok
                    and p_last >= t - 0.15
                    and (p_t, p_uid) < (t_req, ag.uid)
                    and zone.conflict(key, p_key)
                ):
                    return False
        # room behind the exit
        s_exit_last = ev.chain[-1][2]
        d_exit = s_exit_last - (ag.s + ag.hl)
        need_room = d_exit + ag.size[0] + ag.kin.s0
        if gap < need_room and lead_speed < 2.0:
            return False
        for zone, key, _ in ev.chain:
            zone.holders[ag.uid] = key
            zone.pending.pop(ag.uid, None)
        ag.grants.append(ev)
        return True

    # ---------------------------------------------------------------- stepping
    def step(self):
        n = self.step_idx
        t = (n - self.warmup_steps) * DT
        cfg = self.cfg
        center = self._ego_xy()
        # cull
        keep = []
        for ag in self.active:
            if ag is self.ego:
                keep.append(ag)
                continue
            x, y = self._xy(ag)
            gone = math.hypot(x - center[0], y - center[1]) > cfg.active_radius_m + 5.0
            if ag.route is not None and ag.route.done and ag.s >= ag.route.length - 1.0:
                gone = True
            if gone:
                ag.end_step = n
                self._release(ag, everything=True)
            else:
                keep.append(ag)
        self.active = keep
        # spawn to keep the densities
        counts = {"vehicle": 0, "pedestrian": 0, "cyclist": 0}
        for ag in self.active:
            if ag.cls in counts:
                counts[ag.cls] += 1
        if n % 5 == 0:
            self.target = self._targets(center)
        for cls in ("vehicle", "cyclist", "pedestrian"):
            for _ in range(8):
                if counts[cls] >= self.target[cls]:
                    break
                pos = np.array([self._xy(a) for a in self.active])
                if self._try_spawn(
                    cls, center, cfg.spawn_min_radius_m, cfg.active_radius_m, pos, initial=False
                ):
                    counts[cls] += 1
        agents = self.active
        for ag in agents:
            if ag.route is not None:
                if ag.route.length < ag.s + 90.0 and not ag.route.done:
                    self.planner.extend(ag, ag.s + 150.0)
                self._release(ag)
        gap, lead_v, _ = self._perceive(agents)
        nag = len(agents)
        acc = np.zeros(nag)
        for i in sorted(range(nag), key=lambda k: agents[k].uid):
            ag = agents[i]
            if ag.route is None:
                continue
            acc[i] = self._control(ag, t, float(gap[i]), float(lead_v[i]))
        # integrate and record
        for i, ag in enumerate(agents):
            ag.hist_s.append(ag.s)
            ag.hist_v.append(ag.v)
            if ag.route is None:
                continue
            k = ag.kin
            a = float(np.clip(acc[i], -k.b_max, k.a_max))
            v_new = min(max(ag.v + a * DT, 0.0), k.v_max)
            ag.s = ag.s + 0.5 * (ag.v + v_new) * DT
            ag.v = v_new
        self.step_idx += 1

    def _desired(self, ag: Agent, t: float) -> float:
        r = ag.route
        if ag.cls == "pedestrian":
            if t < ag.pause_until:
                return 0.0
            return ag.speed_factor
        if ag.cls == "cyclist":
            return ag.speed_factor
        vst = float(np.interp(ag.s, r.s, r.vstreet))
        if ag.cls == "ego":
            e = self.cfg.ego
            if t >= ag.next_change:
                if ag.rng.random() < e.stop_prob and not ag.grants:
                    ag.stop_until = t + float(ag.rng.uniform(*e.stop_s))
                ag.speed_factor = float(ag.rng.uniform(*e.speed_factor))
                ag.next_change = t + float(ag.rng.uniform(*e.speed_change_s))
            if t < ag.stop_until and not ag.grants:
                return 0.0
        return min(ag.speed_factor * vst, ag.kin.v_max)

    def _control(self, ag: Agent, t: float, gap: float, lead_speed: float) -> float:
        k, r = ag.kin, ag.route
        # pedestrians pause now and then (never in or next to a zone)
        ev = self._next_event(ag)
        if ag.cls == "pedestrian" and t >= ag.pause_until and not ag.grants:
            far = ev is None or ev.s_entry - ag.s > 4.0
            if far and ag.rng.random() < self.cfg.pedestrian.pause_rate_per_s * DT:
                ag.pause_until = t + float(ag.rng.uniform(*self.cfg.pedestrian.pause_s))
        v0 = self._desired(ag, t)
        v = ag.v
        if v0 <= 0.01:
            a_free = -k.b_comf * min(1.0, v / 0.5) if v > 0 else 0.0
        else:
            a_free = k.a_max * (1.0 - (v / v0) ** 4)
            if v > v0:
                a_free = max(a_free, -k.b_comf)
        # obstacles: the real nearest one, and the stop line of an unreserved zone
        obstacles = [(gap, lead_speed)]
        if ev is not None:
            d_entry = ev.s_entry - (ag.s + ag.hl)
            if ag.cls == "pedestrian":
                req = 1.5 + v * DT
            else:
                req = min(v * (k.headway + 2.5) + v * v / (2 * k.b_comf) + 8.0, 55.0)
            granted = False
            if d_entry <= req and gap > d_entry - 0.3:
                granted = self._try_grant(ag, ev, t, gap, lead_speed)
            if not granted:
                obstacles.append((max(d_entry - 0.2, 0.0), 0.0))
        a_int = 0.0
        sq = 2 * math.sqrt(k.a_max * k.b_comf)
        for g, vl in obstacles:
            if not math.isfinite(g):
                continue
            s_star = k.s0 + max(0.0, v * k.headway + v * (v - vl) / sq)
            a_int = min(a_int, -k.a_max * (s_star / max(g, 0.05)) ** 2)
        a = a_free + a_int
        # curve speed limit ahead (centre path)
        d_look = max(v * v / (2 * k.b_comf) + 5.0, 3.0)
        o = np.linspace(0.0, d_look, 16)
        vl_ahead = np.interp(np.minimum(ag.s + o, r.length), r.s, r.vlim)
        over = v > vl_ahead
        if np.any(over):
            need = (vl_ahead[over] ** 2 - v * v) / (2 * np.maximum(o[over], 0.5))
            a = min(a, float(need.min()))
        vl_here = float(np.interp(ag.s + v * DT, r.s, r.vlim))
        if v > vl_here:
            a = min(a, (vl_here - v) / DT)
        # never run past the end of a finished route
        if r.done:
            a = min(a, -k.a_max * ((k.s0 + v * k.headway) / max(r.length - ag.s - 1.0, 0.05)) ** 2)
        return a


def simulate_traffic(
    city: City, cfg: AgentsConfig, entropy: tuple, frames: int
) -> tuple[list[Trajectory], Trajectory, int]:
    """Run the traffic for ``warmup + frames + 1`` steps.

    Returns:
        ``(trajectories, ego_trajectory, warmup_steps)``; global step ``warmup_steps + k`` is
        frame ``k``'s time.
    """
    warm = round(cfg.warmup_s / DT)
    sim = TrafficSim(city, cfg, entropy, frames, warm)
    sim.setup()
    total = warm + frames + 2
    for _ in range(total):
        sim.step()
    out = []
    for ag in sim.agents:
        n = len(ag.hist_s)
        if n == 0:
            continue
        s = np.asarray(ag.hist_s)
        v = np.asarray(ag.hist_v)
        a = np.zeros(n)
        a[:-1] = np.diff(v) / DT
        steps = ag.spawn_step + np.arange(n)
        out.append(Trajectory(ag, steps, s, v, a))
    ego = next(tr for tr in out if tr.agent is sim.ego)
    others = [tr for tr in out if tr.agent is not sim.ego]
    return others, ego, warm
