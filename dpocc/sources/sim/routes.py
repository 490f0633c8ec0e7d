"""Routes: the sampled centre paths agents follow, planned lazily piece by piece through the city.

A vehicle's route runs lane -> intersection movement -> lane ...; a walker's runs sidewalk ->
corner square (-> crosswalk -> far corner square) -> sidewalk ... Each piece through a zone adds
a :class:`ZoneEvent`, the movements the agent must reserve before it enters (see
``reservations.py``). Arc lengths ``s`` are metres along the route from its start.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from dpocc.sources.sim.geometry import PolylineTable, Pose, path_curvature, straight
from dpocc.sources.sim.world import City, Zone

if TYPE_CHECKING:
    from dpocc.sources.sim.agents import Agent, Kinematics

__all__ = [
    "LaneCursor",
    "Planner",
    "Route",
    "WalkCursor",
    "ZoneEvent",
    "ZoneMove",
    "route_table",
]


class LaneCursor(NamedTuple):
    """Where a route's planning continues on a lane.

    Attributes:
        axis, street: the street (``city.streets[axis][street]``).
        sigma: travel direction along the street (+1 = towards +u).
        lane: lane index within that direction (0 = innermost).
        u: street coordinate the next piece starts at, m.
    """

    axis: int
    street: int
    sigma: int
    lane: int
    u: float


class WalkCursor(NamedTuple):
    """Where a route's planning continues on a sidewalk.

    Attributes:
        axis, street: the street (``city.streets[axis][street]``) whose sidewalk it is.
        side: the sidewalk's side in world terms (+1: +y for axis 0, +x for axis 1).
        sigma: walking direction along the street (+1 = towards +u).
        u: street coordinate the next piece starts at, m.
    """

    axis: int
    street: int
    side: int
    sigma: int
    u: float


class ZoneMove(NamedTuple):
    """One movement of a :class:`ZoneEvent`.

    Attributes:
        zone: the zone.
        key: the movement's key in ``zone.movements``.
        s_exit: route arc length at the end of the movement's path, m.
    """

    zone: Zone
    key: tuple
    s_exit: float


@dataclass(eq=False)
class ZoneEvent:
    """A chain of zone movements that must be reserved together before ``s_entry``.

    Attributes:
        s_entry: route arc length at the start of the first movement's path, m.
        chain: the movements in route order.
        crossing: True when the chain contains a signalised crosswalk.
    """

    s_entry: float
    chain: list[ZoneMove]
    crossing: bool = False


class Route:
    """A growing sampled centre path with per-sample speed limits and zone events.

    Pieces are appended by the :class:`Planner`; :meth:`finalize` turns them into the arrays
    the agent moves along, all ``(n,)`` over the ``n`` samples: ``x``, ``y`` (m), ``h``
    (heading, rad, unwrapped), ``s`` (arc length, m), ``vlim`` (the curve speed limit, m/s)
    and ``vstreet`` (the street's speed limit, m/s; 0 on sidewalks).

    Args:
        ds: sample spacing of the pieces, m.
        cursor: where planning starts.
    """

    def __init__(self, ds: float, cursor: LaneCursor | WalkCursor):
        self.ds = ds
        self.cursor = cursor
        self.done = False  # the planner found no way on: the route ends at its last sample
        self.events: list[ZoneEvent] = []
        self._pts: list[np.ndarray] = []
        self._vst: list[np.ndarray] = []
        self.x = self.y = self.h = self.s = self.vlim = self.vstreet = np.zeros(0)

    @property
    def length(self) -> float:
        """Length of the finalised path, m."""
        return float(self.s[-1]) if len(self.s) else 0.0

    def append(self, pts: np.ndarray, vstreet: float) -> None:
        """Append ``(n, 2)`` points (m) with street speed limit ``vstreet`` (m/s); a first
        point equal to the current last one is dropped."""
        if self._pts and np.allclose(self._pts[-1][-1], pts[0]):
            pts = pts[1:]
        if len(pts) == 0:
            return
        self._pts.append(pts)
        self._vst.append(np.full(len(pts), vstreet))

    def sampled_length(self) -> float:
        """Samples appended so far times the spacing ``ds``, m (a cheap bound on the length)."""
        return float(sum(len(p) for p in self._pts)) * self.ds

    def path_length(self) -> float:
        """Length of the polyline appended so far, finalised or not, m."""
        pts = np.concatenate(self._pts) if self._pts else np.zeros((0, 2))
        if len(pts) < 2:
            return 0.0
        return float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))

    def finalize(self, kin: Kinematics) -> None:
        """Rebuild the arrays from every piece; the curve speed limit is
        ``min(sqrt(a_lat / kappa), 0.97 yaw_max / kappa, v_max)`` with the curvature ``kappa``
        (1/m) maximised over +-1 sample."""
        pts = np.concatenate(self._pts)
        self._pts = [pts]
        vst = np.concatenate(self._vst)
        self._vst = [vst]
        s, h, k = path_curvature(pts)
        if len(k) > 2:
            k = np.maximum(k, np.maximum(np.roll(k, 1), np.roll(k, -1)))
        with np.errstate(divide="ignore"):
            vl = np.minimum(
                np.sqrt(kin.a_lat / np.maximum(k, 1e-9)), kin.yaw_max / np.maximum(k, 1e-9) * 0.97
            )
        self.x, self.y, self.h, self.s = pts[:, 0], pts[:, 1], h, s
        self.vlim = np.minimum(vl, kin.v_max)
        self.vstreet = vst

    def pose(self, s: float | np.ndarray) -> Pose:
        """The pose at arc length(s) ``s`` (m), each field shaped like ``s``."""
        return Pose(
            np.interp(s, self.s, self.x),
            np.interp(s, self.s, self.y),
            np.interp(s, self.s, self.h),
        )


def route_table(routes: list[Route]) -> PolylineTable:
    """The finalised arrays of ``routes`` as one :class:`PolylineTable` over arc length (row
    ``i`` is ``routes[i]``; fields ``x``, ``y``, ``h``, ``vlim``, ``vstreet``), so that
    ``table.interp(i, s, "x", "y", "h")`` is ``routes[i].pose(s)`` for many routes at once."""
    fields = ("x", "y", "h", "vlim", "vstreet")
    return PolylineTable(
        [r.s for r in routes], {f: [getattr(r, f) for r in routes] for f in fields}
    )


class Planner:
    """Extends agents' routes through the city, drawing turns from each agent's generator."""

    def __init__(self, city: City):
        self.city = city

    def extend(self, ag: Agent, until: float) -> None:
        """Append pieces until the route reaches about ``until`` (m of arc length) or ends,
        then finalise it."""
        r = ag.route
        changed = False
        while not r.done and r.sampled_length() < until + 5 and self._piece(ag):
            changed = True
        if changed or len(r.s) == 0:
            r.finalize(ag.kin)

    def _piece(self, ag: Agent) -> bool:
        cur = ag.route.cursor
        if isinstance(cur, LaneCursor):
            return self._lane_piece(ag, cur)
        return self._walk_piece(ag, cur)

    def _lane_piece(self, ag: Agent, cur: LaneCursor) -> bool:
        """The lane up to the next stop line, then one movement through the intersection."""
        city, r = self.city, ag.route
        axis, idx, sigma, k, u = cur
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
        s_entry = r.path_length()
        turns = inter.turns_from(axis, k)
        if ag.cls == "vehicle" and ag.body in ("truck", "bus"):
            turns = ["S"]
        elif ag.cls == "cyclist":
            turns = [t for t in turns if t != "L"]
        wts = dict(zip("SRL", ag.turn_weights, strict=True))
        p = np.array([wts[t] for t in turns], dtype=float)
        if p.sum() <= 0:
            p = np.ones(len(turns))
        turn = turns[int(ag.rng.choice(len(turns), p=p / p.sum()))]
        key = ("v", axis, sigma, k, turn)
        mv = inter.movements[key]
        r.append(mv.path, min(st.speed_limit, inter.street(1 - axis).speed_limit))
        s_exit = r.path_length()
        r.events.append(ZoneEvent(s_entry, [ZoneMove(inter, key, s_exit)], False))
        a2, s2, k2 = inter.exit_of(axis, sigma, k, turn)
        st2 = inter.street(a2)
        if turn == "S":
            u2 = inter.approach(axis, sigma)[1]
        else:
            u2 = st.pos + s2 * (st.hw + st.sw + 0.5)
        r.cursor = LaneCursor(st2.axis, st2.index, s2, k2, u2)
        return True

    def _walk_piece(self, ag: Agent, cur: WalkCursor) -> bool:
        """The sidewalk up to the next corner square, then through it (and, when the walker
        turns towards the street, across the crosswalk and through the far square)."""
        city, r, rng = self.city, ag.route, ag.rng
        axis, idx, q, sigma, u = cur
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
        s_entry = r.path_length()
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
        chain.append(ZoneMove(sq, ("q", h_in, h_out), r.path_length()))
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
            chain.append(ZoneMove(inter, key, r.path_length()))
            h2 = h_out
            opts2 = [h for h in (h2, (h2 + 1) % 4, (h2 + 3) % 4) if not far.leads_to_crosswalk(h)]
            h3 = opts2[int(rng.integers(len(opts2)))]
            r.append(far.movements[("q", h2, h3)].path, 0.0)
            chain.append(ZoneMove(far, ("q", h2, h3), r.path_length()))
            last, h_fin = far, h3
        else:
            last, h_fin = sq, h_out
        r.events.append(ZoneEvent(s_entry, chain, crossing))
        exit_pt = last.exit_point(h_fin)
        if h_fin in (0, 2):
            r.cursor = WalkCursor(
                0, last.sy.index, last.qy, 1 if h_fin == 0 else -1, float(exit_pt[0])
            )
        else:
            r.cursor = WalkCursor(
                1, last.sx.index, last.qx, 1 if h_fin == 1 else -1, float(exit_pt[1])
            )
        return True
