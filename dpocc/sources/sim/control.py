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
from dpocc.sources.sim.reservations import next_event, try_grant

__all__ = ["K_PROBES", "Perception", "acceleration", "desired_speed", "perceive"]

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


def perceive(agents: list[Agent]) -> Perception:
    """The nearest corridor obstacle of every agent among ``agents`` (static agents and walkers
    are obstacles too; only agents with a route look)."""
    n = len(agents)
    cx = np.empty(n)
    cy = np.empty(n)
    hd = np.empty(n)
    hl = np.array([a.hl for a in agents])
    hw = np.array([a.hw for a in agents])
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


def desired_speed(ag: Agent, t: float, ego: EgoConfig) -> float:
    """The speed (m/s) ``ag`` wants at time ``t``: walkers and cyclists their own (0 while a
    walker pauses), vehicles ``speed_factor`` x the street limit. The ego redraws its factor
    every ``ego.speed_change_s`` and, when it holds no reservation, sometimes stops."""
    r = ag.route
    if ag.cls == "pedestrian":
        if t < ag.pause_until:
            return 0.0
        return ag.speed_factor
    if ag.cls == "cyclist":
        return ag.speed_factor
    vst = float(np.interp(ag.s, r.s, r.vstreet))
    if ag.cls == "ego":
        if t >= ag.next_change:
            if ag.rng.random() < ego.stop_prob and not ag.grants:
                ag.stop_until = t + float(ag.rng.uniform(*ego.stop_s))
            ag.speed_factor = float(ag.rng.uniform(*ego.speed_factor))
            ag.next_change = t + float(ag.rng.uniform(*ego.speed_change_s))
        if t < ag.stop_until and not ag.grants:
            return 0.0
    return min(ag.speed_factor * vst, ag.kin.v_max)


def acceleration(ag: Agent, t: float, gap: float, lead_speed: float, cfg: AgentsConfig) -> float:
    """The unclipped acceleration (m/s^2) of ``ag`` (with a route) at time ``t``; ``gap`` (m)
    and ``lead_speed`` (m/s) are its :func:`perceive` obstacle. Requests the reservation of
    the next zone event when the agent is close enough, and may start a walker's pause."""
    k, r = ag.kin, ag.route
    # pedestrians pause now and then (never in or next to a zone)
    ev = next_event(ag)
    if ag.cls == "pedestrian" and t >= ag.pause_until and not ag.grants:
        far = ev is None or ev.s_entry - ag.s > 4.0
        if far and ag.rng.random() < cfg.pedestrian.pause_rate_per_s * DT:
            ag.pause_until = t + float(ag.rng.uniform(*cfg.pedestrian.pause_s))
    v0 = desired_speed(ag, t, cfg.ego)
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
