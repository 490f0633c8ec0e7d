"""The procedural city: a street grid, the analytic ground, intersections and their signals.

Layout (right-hand traffic, world frame x east, y north):

* ``streets[0]`` run along x (centre line ``y = pos``), ``streets[1]`` run along y
  (``x = pos``). Every pair meets in a four-way intersection keyed ``(i, j)``: ``i`` indexes
  ``streets[1]``, ``j`` indexes ``streets[0]``.
* A street has ``lanes`` lanes per direction, an optional parking lane on both sides, a 0.3 m
  shoulder, then the curb at ``hw`` from the centre line, then a sidewalk of width ``sw``.
  Street-local coordinates are ``u`` along the street and ``v`` across it (to the left of
  +u); lane ``k`` (0 = innermost) of direction ``sigma`` (+1 = towards +u) is at
  ``v = -sigma (k + 0.5) w``.
* Sidewalks carry two walking lanes (walkers keep right), a furniture strip by the curb and a
  standing strip by the buildings. Sidewalks meet in corner squares; crosswalks continue the
  sidewalks across the carriageway.
* Every intersection is a *zone*: vehicle movements (approach lane -> exit lane) and crosswalk
  movements, with a fixed-time signal whose phases never hold two geometrically conflicting
  movements. Corner squares are unsignalled zones of pedestrian movements. Traffic
  (``reservations.py``) reserves zones movement by movement, so agents never collide in them.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from dpocc.sources.sim.config import SceneConfig
from dpocc.sources.sim.geometry import bezier_turn, straight

__all__ = [
    "City",
    "Ground",
    "Intersection",
    "Movement",
    "Request",
    "Square",
    "Street",
    "Zone",
    "build_city",
]

SHOULDER = 0.3
CURB_LANE = 1.3  # walking lane next to the curb, m from the curb
INNER_LANE = 2.4  # walking lane by the buildings
FURNITURE = 0.45  # poles and trees, m from the curb
STOP_BACK = 1.0  # stop line before the crosswalk
EXIT_PAST = 0.5  # exit line after the far crosswalk
VEH_DISC_R = 1.26  # disc chain covering a 5.6 x 2.1 m design vehicle (5 discs 1.4 m apart)
VEH_DISC_OFFS = np.array([-2.8, -1.4, 0.0, 1.4, 2.8])
PED_R = 0.45
CONFLICT_MARGIN = {("v", "v"): 0.3, ("v", "p"): 0.4, ("p", "v"): 0.4, ("p", "p"): 0.1}


@dataclass
class Street:
    """One straight street of the grid (see the module docstring for coordinates)."""

    axis: int
    index: int
    pos: float
    lanes: int
    lane_w: float
    parking: bool
    parking_w: float
    sw: float
    speed_limit: float

    @property
    def hw(self) -> float:
        """Half width of the carriageway (centre line to curb), m."""
        return self.lanes * self.lane_w + (self.parking_w if self.parking else 0.0) + SHOULDER

    def point(self, u, v):
        """World ``(..., 2)`` of street coordinates ``(u, v)``."""
        u, v = np.broadcast_arrays(np.asarray(u, float), np.asarray(v, float))
        if self.axis == 0:
            return np.stack([u, self.pos + v], axis=-1)
        return np.stack([self.pos - v, u], axis=-1)

    def heading(self, sigma: int) -> float:
        """World heading of travel direction ``sigma`` along the street, rad."""
        base = 0.0 if self.axis == 0 else math.pi / 2
        return base if sigma > 0 else base + math.pi

    def lane_v(self, sigma: int, k: int) -> float:
        return -sigma * (k + 0.5) * self.lane_w

    def parking_v(self, side: int) -> float:
        """``v`` of the parking-lane centre on side ``side`` (+1 = +v)."""
        return side * (self.lanes * self.lane_w + self.parking_w / 2)

    def walk_lateral(self, q: int, sigma: int) -> float:
        """World lateral coordinate (y for axis 0, x for axis 1) of a walking lane.

        ``q`` is the side in world terms (+1: +y for axis 0, +x for axis 1); walkers heading
        ``sigma`` keep right, so the curb lane serves the direction that has the curb on its
        right.
        """
        curb_side = sigma == q if self.axis == 0 else sigma == -q
        off = CURB_LANE if curb_side else INNER_LANE
        return self.pos + q * (self.hw + off)

    def side_lateral(self, q: int, from_curb: float) -> float:
        return self.pos + q * (self.hw + from_curb)


class Ground:
    """Analytic ground: a slight plane plus smooth undulation, sidewalks raised by a curb.

    ``height(x, y)`` is the carriageway level; outside every street's carriageway (sidewalks,
    lots) the surface is ``curb_height`` higher. ``streets=None`` means no curbs at all (the
    whole plane is carriageway). Coordinates may be given in a frame shifted by ``-offset``
    (see :meth:`shifted`) to keep float32 ray casting precise.
    """

    def __init__(
        self, slope=(0.0, 0.0), waves=(), curb_height: float = 0.0, streets=None, offset=(0.0, 0.0)
    ):
        self.slope = (float(slope[0]), float(slope[1]))
        self.waves = [tuple(float(x) for x in w) for w in waves]  # (amp, kx, ky, phase)
        self.curb_height = float(curb_height)
        self.streets = (
            None
            if streets is None
            else [
                (int(a), float(p), float(h))
                for a, p, h in streets  # axis, pos, half width
            ]
        )
        self.offset = (float(offset[0]), float(offset[1]))

    @classmethod
    def flat(cls, z: float = 0.0) -> Ground:
        """The plane ``z = const`` without curbs."""
        g = cls()
        g.waves = [(float(z), 0.0, 0.0, math.pi / 2)] if z else []
        return g

    def shifted(self, offset, center=None, radius: float | None = None) -> Ground:
        """The same ground for coordinates ``world - offset``; keeps only streets near
        ``center`` (world) when ``radius`` is given."""
        streets = self.streets
        if streets is not None and center is not None and radius is not None:
            streets = [
                s
                for s in streets
                if abs((center[1] if s[0] == 0 else center[0]) - s[1]) < radius + s[2]
            ]
        return Ground(
            self.slope,
            self.waves,
            self.curb_height,
            streets,
            (self.offset[0] + offset[0], self.offset[1] + offset[1]),
        )

    def height(self, x, y):
        """Carriageway height at ``(x, y)`` (shifted coordinates), m."""
        ox, oy = self.offset
        a, b = self.slope
        if isinstance(x, np.ndarray) and x.dtype == np.float32:
            f = np.float32
            z = f(a) * x + f(b) * y + f(a * ox + b * oy)
            for amp, kx, ky, ph in self.waves:
                z += f(amp) * np.sin(f(kx) * x + f(ky) * y + f(ph + kx * ox + ky * oy))
            return z
        z = a * (x + ox) + b * (y + oy)
        for amp, kx, ky, ph in self.waves:
            z = z + amp * np.sin(kx * x + ky * y + (ph + kx * ox + ky * oy))
        return z

    def gradient(self, x, y):
        """``(dz/dx, dz/dy)`` of :meth:`height`."""
        ox, oy = self.offset
        a, b = self.slope
        dt = np.dtype(
            np.float32 if isinstance(x, np.ndarray) and x.dtype == np.float32 else np.float64
        )
        gx = np.full(np.shape(x), a, dtype=dt)
        gy = np.full(np.shape(y), b, dtype=dt)
        for amp, kx, ky, ph in self.waves:
            if kx == 0 and ky == 0:
                continue
            c = dt.type(amp) * np.cos(
                dt.type(kx) * x + dt.type(ky) * y + dt.type(ph + kx * ox + ky * oy)
            )
            gx += dt.type(kx) * c
            gy += dt.type(ky) * c
        return gx, gy

    def height_gradient(self, x, y):
        """``(height(x, y), *gradient(x, y))``, the same numbers, with each wave's phase
        computed once for both (float32 arrays; other inputs call the two)."""
        if not (isinstance(x, np.ndarray) and x.dtype == np.float32):
            return (self.height(x, y), *self.gradient(x, y))
        f = np.float32
        ox, oy = self.offset
        a, b = self.slope
        z = f(a) * x + f(b) * y + f(a * ox + b * oy)
        gx = np.full(np.shape(x), a, dtype=f)
        gy = np.full(np.shape(y), b, dtype=f)
        for amp, kx, ky, ph in self.waves:
            phase = f(kx) * x + f(ky) * y + f(ph + kx * ox + ky * oy)
            z += f(amp) * np.sin(phase)
            if kx == 0 and ky == 0:
                continue
            c = f(amp) * np.cos(phase)
            gx += f(kx) * c
            gy += f(ky) * c
        return z, gx, gy

    def is_road(self, x, y):
        """True on a carriageway (everywhere when the ground has no streets)."""
        if self.streets is None:
            return np.ones(np.shape(x), dtype=bool)
        ox, oy = self.offset
        road = np.zeros(np.shape(x), dtype=bool)
        for axis, pos, hw in self.streets:
            if axis == 0:
                road |= np.abs(y + (oy - pos)) < hw
            else:
                road |= np.abs(x + (ox - pos)) < hw
        return road

    def surface(self, x, y):
        """Surface height including curbs, m."""
        z = self.height(x, y)
        if self.curb_height and self.streets is not None:
            z = z + self.curb_height * ~self.is_road(x, y)
        return z


# --------------------------------------------------------------------------------------------
# zones


@dataclass
class Movement:
    """One way through a zone.

    Attributes:
        key: hashable id within the zone.
        kind: ``"v"`` (vehicle) or ``"p"`` (pedestrian).
        path: ``(n, 2)`` world points of the centre path from entry to exit.
        entry_lane: id of the lane it comes from; movements sharing it never conflict (their
            agents follow each other in the lane).
        exit_lane: id of the lane it leaves on.
        body: ``(m, 2)`` points covering every place the agent's body can be while holding it.
        radius: disc radius around ``body`` points.
    """

    key: tuple
    kind: str
    path: np.ndarray
    entry_lane: tuple
    exit_lane: tuple
    body: np.ndarray
    radius: float


class Request(NamedTuple):
    """An agent's waiting request for a movement of a zone.

    Attributes:
        first_t: time of the first request, s (requests are served in this order).
        key: the movement's key.
        signal_ok: whether the signal allowed the movement at the latest request.
        last_t: time of the latest request, s (refreshed every step while the agent waits).
    """

    first_t: float
    key: tuple
    signal_ok: bool
    last_t: float


class Zone:
    """Mutually exclusive reservation of conflicting movements (see ``reservations.py``).

    Attributes:
        holders: agent uid -> key of the movement it holds.
        pending: agent uid -> its waiting :class:`Request`.
    """

    def __init__(self, key: tuple):
        self.key = key
        self.movements: dict[tuple, Movement] = {}
        self._conflict: dict[tuple, bool] = {}
        self.holders: dict[int, tuple] = {}
        self.pending: dict[int, Request] = {}

    def conflict(self, a: tuple, b: tuple) -> bool:
        """True when agents on movements ``a`` and ``b`` could touch."""
        if a == b:
            return False
        k = (a, b) if a <= b else (b, a)
        hit = self._conflict.get(k)
        if hit is None:
            ma, mb = self.movements[a], self.movements[b]
            if ma.entry_lane == mb.entry_lane:
                hit = False
            else:
                lim = ma.radius + mb.radius + CONFLICT_MARGIN[(ma.kind, mb.kind)]
                lo = np.minimum(ma.body.min(0), mb.body.min(0))
                if np.any(ma.body.min(0) > mb.body.max(0) + lim) or np.any(
                    mb.body.min(0) > ma.body.max(0) + lim
                ):
                    hit = False
                else:
                    a_b = ma.body - lo
                    b_b = mb.body - lo
                    hit = False
                    for chunk in range(0, len(a_b), 256):
                        d2 = ((a_b[chunk : chunk + 256, None, :] - b_b[None, :, :]) ** 2).sum(-1)
                        if d2.min() < lim * lim:
                            hit = True
                            break
            self._conflict[k] = hit
        return hit

    # signals: unsignalled by default
    def allowed(self, key: tuple, t: float) -> bool:
        return True

    def green_left(self, key: tuple, t: float) -> float:
        return math.inf

    def recently_green(self, key: tuple, t: float) -> bool:
        return True

    def clearance(self, key: tuple) -> float:
        return 0.0


def _veh_body(path: np.ndarray) -> np.ndarray:
    d = np.gradient(path, axis=0)
    d /= np.linalg.norm(d, axis=1, keepdims=True) + 1e-12
    pts = path[:, None, :] + VEH_DISC_OFFS[None, :, None] * d[:, None, :]
    return pts.reshape(-1, 2)[::2] if len(path) > 40 else pts.reshape(-1, 2)


class Intersection(Zone):
    """A four-way signalised intersection of ``sx`` (axis 1, index i) and ``sy`` (axis 0, j).

    Vehicle movement keys: ``("v", axis, sigma, lane, turn)`` with ``turn`` in S/R/L and
    ``axis``/``sigma`` those of the approach street. Crosswalk keys:
    ``("c", crossed_axis, side, sigma)``: crossing the street of ``crossed_axis`` on world side
    ``side`` of the other street, walking towards ``sigma``.
    """

    def __init__(self, sx: Street, sy: Street, rng: np.random.Generator, cfg: SceneConfig):
        super().__init__(("I", sx.index, sy.index))
        self.sx, self.sy = sx, sy
        self.center = np.array([sx.pos, sy.pos])
        self.lefts = bool(rng.random() < cfg.left_turn_prob)
        self.ped = bool(rng.random() < cfg.ped_crossing_prob)
        for axis in (0, 1):
            s = self.street(axis)
            for sigma in (1, -1):
                for k in range(s.lanes):
                    for turn in self.turns_from(axis, k):
                        self._add_vehicle(axis, sigma, k, turn)
        if self.ped:
            for crossed in (0, 1):
                for side in (1, -1):
                    for sigma in (1, -1):
                        self._add_crosswalk(crossed, side, sigma)
        self._build_signal(rng, cfg)

    def street(self, axis: int) -> Street:
        return self.sy if axis == 0 else self.sx

    def turns_from(self, axis: int, k: int) -> list[str]:
        n = self.street(axis).lanes
        turns = ["S"]
        if k == n - 1:
            turns.append("R")
        if k == 0 and self.lefts:
            turns.append("L")
        return turns

    def approach(self, axis: int, sigma: int) -> tuple[float, float]:
        """``(stop_u, exit_u)`` along the approach street for straight travel."""
        cross = self.street(1 - axis)
        uc = cross.pos
        return (
            uc - sigma * (cross.hw + cross.sw + STOP_BACK),
            uc + sigma * (cross.hw + cross.sw + EXIT_PAST),
        )

    def exit_of(self, axis: int, sigma: int, k: int, turn: str) -> tuple[int, int, int]:
        """``(axis, sigma, lane)`` of the lane a movement leaves on."""
        if turn == "S":
            return axis, sigma, k
        h = self.street(axis).heading(sigma)
        h2 = h - math.pi / 2 if turn == "R" else h + math.pi / 2
        axis2 = 1 - axis
        dx, dy = math.cos(h2), math.sin(h2)
        sigma2 = (1 if dx > 0 else -1) if axis2 == 0 else (1 if dy > 0 else -1)
        lanes2 = self.street(axis2).lanes
        return axis2, sigma2, (lanes2 - 1 if turn == "R" else 0)

    def _add_vehicle(self, axis, sigma, k, turn):
        s = self.street(axis)
        stop_u, exit_u = self.approach(axis, sigma)
        v = s.lane_v(sigma, k)
        p0 = s.point(stop_u, v)
        h0 = s.heading(sigma)
        a2, s2, k2 = self.exit_of(axis, sigma, k, turn)
        if turn == "S":
            p3, h3 = s.point(exit_u, v), h0
            path = straight(p0, p3, 0.25)
        else:
            t = self.street(a2)
            u3 = s.pos + s2 * (s.hw + s.sw + EXIT_PAST)
            p3 = t.point(u3, t.lane_v(s2, k2))
            h3 = t.heading(s2)
            path = bezier_turn(p0, h0, p3, h3, 0.25)
        ext0 = straight(p0 - 3.0 * np.array([math.cos(h0), math.sin(h0)]), p0, 0.5)
        ext1 = straight(p3, p3 + 3.0 * np.array([math.cos(h3), math.sin(h3)]), 0.5)
        body = _veh_body(np.concatenate([ext0, path, ext1]))
        key = ("v", axis, sigma, k, turn)
        self.movements[key] = Movement(
            key, "v", path, ("L", axis, sigma, k), ("L", a2, s2, k2), body, VEH_DISC_R
        )

    def crosswalk_path(self, crossed: int, side: int, sigma: int) -> np.ndarray:
        s = self.street(crossed)  # the street being crossed
        other = self.street(1 - crossed)  # whose sidewalk the crosswalk continues
        lat = other.walk_lateral(side, sigma)
        u0, u1 = s.pos - sigma * s.hw, s.pos + sigma * s.hw
        if crossed == 0:  # crossing an x-street: walking along y at x = lat
            return straight((lat, u0), (lat, u1), 0.1)
        return straight((u0, lat), (u1, lat), 0.1)

    def _add_crosswalk(self, crossed, side, sigma):
        path = self.crosswalk_path(crossed, side, sigma)
        key = ("c", crossed, side, sigma)
        lane = ("W", 1 - crossed, self.street(1 - crossed).index, side, sigma)
        self.movements[key] = Movement(key, "p", path, lane, lane, path[::2], PED_R)

    def _build_signal(self, rng, cfg: SceneConfig):
        keys = list(self.movements)
        plans = []
        for axis in (0, 1):
            straight_keys = [k for k in keys if k[0] == "v" and k[1] == axis and k[4] == "S"]
            if self.ped:
                walk = [k for k in keys if k[0] == "c" and k[1] == 1 - axis]
                turns = [k for k in keys if k[0] == "v" and k[1] == axis and k[4] != "S"]
                plans.append((straight_keys + walk, cfg.green_s))
                plans.append((turns, cfg.turn_green_s))
            else:
                rights = [k for k in keys if k[0] == "v" and k[1] == axis and k[4] == "R"]
                lefts = [k for k in keys if k[0] == "v" and k[1] == axis and k[4] == "L"]
                plans.append((straight_keys + rights, cfg.green_s))
                if lefts:
                    plans.append((lefts, cfg.turn_green_s))
        self.phases: list[tuple[frozenset, float, float]] = []
        for group, green_range in plans:
            if not group:
                continue
            green = float(rng.uniform(*green_range))
            clear = float(rng.uniform(*cfg.clearance_s))
            subsets: list[list[tuple]] = []
            for k in group:  # greedy split into conflict-free subsets
                for sub in subsets:
                    if not any(self.conflict(k, o) for o in sub):
                        sub.append(k)
                        break
                else:
                    subsets.append([k])
            for sub in subsets:
                self.phases.append((frozenset(sub), green, clear))
        self.cycle = sum(g + c for _, g, c in self.phases)
        self.offset = float(rng.uniform(0, self.cycle))
        self._phase_of = {}
        for idx, (members, _, _) in enumerate(self.phases):
            for k in members:
                self._phase_of[k] = idx
        starts, t = [], 0.0
        for _, g, c in self.phases:
            starts.append(t)
            t += g + c
        self._starts = starts

    def _clock(self, key, t):
        idx = self._phase_of[key]
        tc = (t + self.offset) % self.cycle
        start = self._starts[idx]
        green, clear = self.phases[idx][1], self.phases[idx][2]
        return (tc - start) % self.cycle, green, clear

    def allowed(self, key, t):
        el, green, _ = self._clock(key, t)
        return el < green

    def green_left(self, key, t):
        el, green, _ = self._clock(key, t)
        return green - el if el < green else 0.0

    def recently_green(self, key, t):
        el, green, clear = self._clock(key, t)
        return el < green + clear

    def clearance(self, key):
        return self.phases[self._phase_of[key]][2]


HEADINGS = ((1, 0), (0, 1), (-1, 0), (0, -1))  # heading index -> unit vector


class Square(Zone):
    """A sidewalk corner square at intersection ``(i, j)``, quadrant ``(qx, qy)``.

    Movement keys ``("q", h_in, h_out)`` with heading indices 0 +x, 1 +y, 2 -x, 3 -y; U-turns
    are not movements.
    """

    def __init__(self, sx: Street, sy: Street, qx: int, qy: int):
        super().__init__(("Q", sx.index, sy.index, qx, qy))
        self.sx, self.sy, self.qx, self.qy = sx, sy, qx, qy
        x_in, x_out = sx.pos + qx * sx.hw, sx.pos + qx * (sx.hw + sx.sw)
        y_in, y_out = sy.pos + qy * sy.hw, sy.pos + qy * (sy.hw + sy.sw)
        self.x_edges = (min(x_in, x_out), max(x_in, x_out))
        self.y_edges = (min(y_in, y_out), max(y_in, y_out))
        for hi in range(4):
            for ho in range(4):
                if (ho - hi) % 4 != 2:
                    self._add(hi, ho)

    def lane_lateral(self, h: int) -> float:
        """Lateral coordinate of the walking lane used with heading ``h`` in this square."""
        if h in (0, 2):  # walking along x on the x-street's (axis 0) sidewalk, side qy
            return self.sy.walk_lateral(self.qy, 1 if h == 0 else -1)
        return self.sx.walk_lateral(self.qx, 1 if h == 1 else -1)

    def lane_id(self, h: int) -> tuple:
        if h in (0, 2):
            return ("W", 0, self.sy.index, self.qy, 1 if h == 0 else -1)
        return ("W", 1, self.sx.index, self.qx, 1 if h == 1 else -1)

    def entry_point(self, h: int) -> np.ndarray:
        lat = self.lane_lateral(h)
        if h == 0:
            return np.array([self.x_edges[0], lat])
        if h == 2:
            return np.array([self.x_edges[1], lat])
        if h == 1:
            return np.array([lat, self.y_edges[0]])
        return np.array([lat, self.y_edges[1]])

    def exit_point(self, h: int) -> np.ndarray:
        lat = self.lane_lateral(h)
        if h == 0:
            return np.array([self.x_edges[1], lat])
        if h == 2:
            return np.array([self.x_edges[0], lat])
        if h == 1:
            return np.array([lat, self.y_edges[1]])
        return np.array([lat, self.y_edges[0]])

    def leads_to_crosswalk(self, h: int) -> bool:
        """True when leaving with heading ``h`` enters a crosswalk (towards the street)."""
        ux, uy = HEADINGS[h]
        return (ux != 0 and ux == -self.qx) or (uy != 0 and uy == -self.qy)

    def _add(self, hi, ho):
        p0, p3 = self.entry_point(hi), self.exit_point(ho)
        if hi == ho:
            path = straight(p0, p3, 0.1)
        else:
            path = bezier_turn(p0, hi * math.pi / 2, p3, ho * math.pi / 2, 0.1)
        key = ("q", hi, ho)
        self.movements[key] = Movement(
            key, "p", path, self.lane_id(hi), self.lane_id(ho), path[::2], PED_R
        )


# --------------------------------------------------------------------------------------------
# the city


@dataclass
class City:
    """Street grid, ground and lazily built zones of one segment."""

    streets: tuple[list[Street], list[Street]]
    ground: Ground
    cfg: SceneConfig
    seed_entropy: tuple
    _zones: dict = field(default_factory=dict)

    def positions(self, axis: int) -> list[float]:
        return [s.pos for s in self.streets[axis]]

    def next_cross(self, street: Street, u: float, sigma: int, strict: float = 0.0):
        """Index (into ``streets[1 - axis]``) of the next cross street ahead of ``u``, or None.

        A cross street counts as ahead while ``u`` is before its stop line (``strict`` adds to
        the distance that must remain).
        """
        cross = self.streets[1 - street.axis]
        pos = [c.pos for c in cross]
        if sigma > 0:
            idx = bisect.bisect_right(pos, u)
            while idx < len(cross) and cross[idx].pos - cross[idx].hw - cross[idx].sw < u + strict:
                idx += 1
            return idx if idx < len(cross) else None
        idx = bisect.bisect_left(pos, u) - 1
        while idx >= 0 and cross[idx].pos + cross[idx].hw + cross[idx].sw > u - strict:
            idx -= 1
        return idx if idx >= 0 else None

    def intersection(self, i: int, j: int) -> Intersection:
        key = ("I", i, j)
        z = self._zones.get(key)
        if z is None:
            ss = np.random.SeedSequence([*self.seed_entropy, 7, i, j])
            z = Intersection(
                self.streets[1][i], self.streets[0][j], np.random.default_rng(ss), self.cfg
            )
            self._zones[key] = z
        return z

    def square(self, i: int, j: int, qx: int, qy: int) -> Square:
        key = ("Q", i, j, qx, qy)
        z = self._zones.get(key)
        if z is None:
            z = Square(self.streets[1][i], self.streets[0][j], qx, qy)
            self._zones[key] = z
        return z


def _draw_street(rng, cfg: SceneConfig, axis: int, index: int, pos: float) -> Street:
    lanes = int(
        rng.choice([1, 2, 3], p=np.asarray(cfg.lane_count_weights) / sum(cfg.lane_count_weights))
    )
    limit = {1: (8.5, 11.5), 2: (11.0, 14.0), 3: (13.0, 16.5)}[lanes]
    return Street(
        axis=axis,
        index=index,
        pos=pos,
        lanes=lanes,
        lane_w=float(rng.uniform(*cfg.lane_width_m)),
        parking=bool(rng.random() < cfg.parking_prob),
        parking_w=cfg.parking_width_m,
        sw=float(rng.uniform(*cfg.sidewalk_width_m)),
        speed_limit=float(rng.uniform(*limit)),
    )


def build_city(cfg: SceneConfig, entropy: tuple, extent: float) -> City:
    """Draw the street grid (covering ``[-extent, extent]^2``) and the ground of a segment.

    The ego starts at the world origin heading +x on the ``streets[0]`` street with
    ``pos = 0``, at least 25 m from the nearest crosswalk.
    """
    rng = np.random.default_rng(np.random.SeedSequence([*entropy, 1]))
    streets: list[list[Street]] = [[], []]
    for axis in (0, 1):
        anchor = _draw_street(rng, cfg, axis, 0, 0.0)
        if axis == 1:
            anchor.pos = anchor.hw + anchor.sw + float(rng.uniform(25.0, cfg.block_length_m[1]))
        fwd, back = [anchor], [anchor]
        while fwd[-1].pos < extent:
            a = fwd[-1]
            b = _draw_street(rng, cfg, axis, 0, 0.0)
            b.pos = a.pos + a.hw + a.sw + float(rng.uniform(*cfg.block_length_m)) + b.hw + b.sw
            fwd.append(b)
        while back[-1].pos > -extent:
            a = back[-1]
            b = _draw_street(rng, cfg, axis, 0, 0.0)
            b.pos = a.pos - a.hw - a.sw - float(rng.uniform(*cfg.block_length_m)) - b.hw - b.sw
            back.append(b)
        row = back[:0:-1] + fwd
        for i, s in enumerate(row):
            s.index = i
        streets[axis] = row
    a = float(rng.uniform(-1, 1)) * cfg.ground_slope_max
    b = float(rng.uniform(-1, 1)) * cfg.ground_slope_max
    waves = []
    if cfg.ground_undulation_m > 0:
        for _ in range(3):
            wl = float(rng.uniform(15.0, 60.0))
            ang = float(rng.uniform(0, 2 * np.pi))
            k = 2 * np.pi / wl
            waves.append(
                (
                    cfg.ground_undulation_m / 3 * float(rng.uniform(0.5, 1.5)),
                    k * math.cos(ang),
                    k * math.sin(ang),
                    float(rng.uniform(0, 2 * np.pi)),
                )
            )
    ground_streets = [(s.axis, s.pos, s.hw) for ax in (0, 1) for s in streets[ax]]
    ground = Ground((a, b), waves, cfg.curb_height_m, ground_streets)
    return City((streets[0], streets[1]), ground, cfg, tuple(entropy))
