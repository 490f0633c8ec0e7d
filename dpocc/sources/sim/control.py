"""Longitudinal control: the nearest obstacle in each agent's corridor and the IDM.

* :func:`perceive` finds, per agent, the nearest other agent whose footprint the front of the
  agent would touch along its path, probing ``K_PROBES`` points up to a look-ahead distance.
* :func:`acceleration` is the intelligent driver model (IDM) against that obstacle and the stop
  line of a zone the agent holds no reservation for (requesting the reservation on the way),
  capped by a curve speed limit looked ahead with the comfortable deceleration. The caller
  clips it to ``[-max_decel, max_accel]``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from dpocc.sources.sim.agents import DT, Agent
from dpocc.sources.sim.config import AgentsConfig, EgoConfig
from dpocc.sources.sim.geometry import PolylineTable
from dpocc.sources.sim.reservations import next_event, try_grant
from dpocc.sources.sim.routes import route_table

__all__ = [
    "K_PROBES",
    "Perception",
    "RouteAhead",
    "acceleration",
    "desired_speed",
    "look_ahead",
    "perceive",
]

K_PROBES = 32
"""Points probed along each agent's path for obstacles."""


class Perception(NamedTuple):
    """The nearest corridor obstacle of each agent, ``(n,)`` arrays over the agents.

    Attributes:
        gap: free distance ahead of the agent's front, m (inf: none).
        lead_speed: the obstacle's speed projected on the agent's heading, m/s (>= 0).
    """

    gap: np.ndarray
    lead_speed: np.ndarray


def perceive(agents: list[Agent], table: PolylineTable | None = None) -> Perception:
    """The nearest corridor obstacle of every agent among ``agents`` (static agents and walkers
    are obstacles too; only agents with a route look). ``table`` is
    :func:`~dpocc.sources.sim.routes.route_table` of the routes of the agents that have one,
    in their order (made here when not given)."""
    n = len(agents)
    cx = np.empty(n)
    cy = np.empty(n)
    hd = np.empty(n)
    hl = np.array([a.hl for a in agents])
    hw = np.array([a.hw for a in agents])
    reach = np.zeros(n)
    probes = np.zeros((n, K_PROBES, 2))
    offs = np.zeros((n, K_PROBES))
    has_route = np.array([a.route is not None for a in agents], dtype=bool)
    for i, a in enumerate(agents):
        if a.route is None:
            cx[i], cy[i], hd[i] = a.static_pose
    routed = [a for a in agents if a.route is not None]
    if routed:
        if table is None:
            table = route_table([a.route for a in routed])
        ir = np.nonzero(has_route)[0]
        rows = np.arange(len(routed))
        cx[ir], cy[ir], hd[ir] = table.interp(rows, [a.s for a in routed], "x", "y", "h")
        d = np.array(
            [
                3.0
                if a.cls == "pedestrian"
                else min(60.0, max(15.0, a.v * a.v / (2 * a.kin.b_comf) + a.v * 2.5 + 10.0))
                for a in routed
            ]
        )
        front = np.array([a.s + a.hl - a.hw for a in routed])
        o = np.linspace(0.0, d, K_PROBES, axis=1)  # (routed, K_PROBES) m ahead of the front
        sp = np.minimum(front[:, None] + o, np.array([a.route.length for a in routed])[:, None])
        probes[ir, :, 0], probes[ir, :, 1] = table.interp(rows[:, None], sp, "x", "y")
        offs[ir] = o
        reach[ir] = d
    gap = np.full(n, np.inf)
    lead_v = np.zeros(n)
    if n < 2:
        return Perception(gap, lead_v)
    rad = np.hypot(hl, hw)
    dd = np.hypot(cx[:, None] - cx[None, :], cy[:, None] - cy[None, :])
    cand = (dd < (reach + hl + hw + 1.0)[:, None] + rad[None, :]) & has_route[:, None]
    np.fill_diagonal(cand, False)
    ii, jj = np.nonzero(cand)
    if len(ii) == 0:
        return Perception(gap, lead_v)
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
    # per looking agent, the candidate with the smallest gap
    order = np.lexsort((g, ii))
    ii_s = ii[order]
    sel = order[np.r_[True, ii_s[1:] != ii_s[:-1]]]
    gap[ii[sel]] = g[sel]
    lead_v[ii[sel]] = vproj[sel]
    return Perception(gap, lead_v)


class RouteAhead(NamedTuple):
    """What each agent's route holds for it now, ``(n,)`` arrays over the agents with a route.

    Attributes:
        street_limit: the street's speed limit where the agent is (``Route.vstreet``), m/s.
        curve_accel: the largest acceleration that respects the curve speed limit ahead
            (``Route.vlim``, looked ahead with the comfortable deceleration) and within the
            next step, m/s^2 (inf: no limit binds).
    """

    street_limit: np.ndarray
    curve_accel: np.ndarray


def look_ahead(agents: list[Agent], table: PolylineTable) -> RouteAhead:
    """:class:`RouteAhead` of ``agents`` (all with a route); ``table`` is
    :func:`~dpocc.sources.sim.routes.route_table` of their routes, in their order."""
    rows = np.arange(len(agents))
    s = np.array([a.s for a in agents])
    v = np.array([a.v for a in agents])
    (street,) = table.interp(rows, s, "vstreet")
    d_look = np.array([max(a.v * a.v / (2 * a.kin.b_comf) + 5.0, 3.0) for a in agents])
    o = np.linspace(0.0, d_look, 16, axis=1)  # (n, 16) m ahead
    length = np.array([a.route.length for a in agents])
    (vl_ahead,) = table.interp(rows[:, None], np.minimum(s[:, None] + o, length[:, None]), "vlim")
    need = (vl_ahead**2 - (v * v)[:, None]) / (2 * np.maximum(o, 0.5))
    accel = np.where(v[:, None] > vl_ahead, need, np.inf).min(axis=1, initial=np.inf)
    (vl_here,) = table.interp(rows, s + v * DT, "vlim")
    accel = np.minimum(accel, np.where(v > vl_here, (vl_here - v) / DT, np.inf))
    return RouteAhead(street, accel)


def desired_speed(ag: Agent, t: float, ego: EgoConfig, street_limit: float) -> float:
    """The speed (m/s) ``ag`` wants at time ``t``: walkers and cyclists their own (0 while a
    walker pauses), vehicles ``speed_factor`` x the street limit ``street_limit`` (m/s). The
    ego redraws its factor every ``ego.speed_change_s`` and, when it holds no reservation,
    sometimes stops."""
    if ag.cls == "pedestrian":
        if t < ag.pause_until:
            return 0.0
        return ag.speed_factor
    if ag.cls == "cyclist":
        return ag.speed_factor
    vst = street_limit
    if ag.cls == "ego":
        if t >= ag.next_change:
            if ag.rng.random() < ego.stop_prob and not ag.grants:
                ag.stop_until = t + float(ag.rng.uniform(*ego.stop_s))
            ag.speed_factor = float(ag.rng.uniform(*ego.speed_factor))
            ag.next_change = t + float(ag.rng.uniform(*ego.speed_change_s))
        if t < ag.stop_until and not ag.grants:
            return 0.0
    return min(ag.speed_factor * vst, ag.kin.v_max)


def acceleration(
    ag: Agent, t: float, gap: float, lead_speed: float, ahead: RouteAhead, cfg: AgentsConfig
) -> float:
    """The unclipped acceleration (m/s^2) of ``ag`` (with a route) at time ``t``; ``gap`` (m)
    and ``lead_speed`` (m/s) are its :func:`perceive` obstacle, ``ahead`` its
    :class:`RouteAhead` (floats). Requests the reservation of the next zone event when the
    agent is close enough, and may start a walker's pause."""
    k, r = ag.kin, ag.route
    # pedestrians pause now and then (never in or next to a zone)
    ev = next_event(ag)
    if ag.cls == "pedestrian" and t >= ag.pause_until and not ag.grants:
        far = ev is None or ev.s_entry - ag.s > 4.0
        if far and ag.rng.random() < cfg.pedestrian.pause_rate_per_s * DT:
            ag.pause_until = t + float(ag.rng.uniform(*cfg.pedestrian.pause_s))
    v0 = desired_speed(ag, t, cfg.ego, float(ahead.street_limit))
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
            granted = try_grant(ag, ev, t, gap, lead_speed)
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
    a = min(a, float(ahead.curve_accel))
    # never run past the end of a finished route
    if r.done:
        a = min(a, -k.a_max * ((k.s0 + v * k.headway) / max(r.length - ag.s - 1.0, 0.05)) ** 2)
    return a
