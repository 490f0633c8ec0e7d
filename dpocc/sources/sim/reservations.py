"""Zone reservations: how agents take turns through intersections and corner squares.

Before entering an intersection or a corner square an agent must hold a reservation for its
movement (and, for a pedestrian crossing, for the whole square -> crosswalk -> square chain, so
it never waits in the road). A reservation is granted only when the signal allows the
movement, no holder of a geometrically conflicting movement remains, no earlier request of a
conflicting movement waits, and (vehicles) there is room behind the exit. Times ``t`` are s
from the first frame, distances m of route arc length.
"""

from __future__ import annotations

import math

from dpocc.sources.sim.agents import Agent
from dpocc.sources.sim.routes import ZoneEvent
from dpocc.sources.sim.world import Request

__all__ = ["next_event", "release", "try_grant"]


def next_event(ag: Agent) -> ZoneEvent | None:
    """The first zone event on ``ag``'s route ahead of its front (0.5 m of slack) that it
    holds no reservation for, or None."""
    for ev in ag.route.events:
        if ev.s_entry >= ag.s + ag.hl - 0.5 and ev not in ag.grants:
            return ev
    return None


def release(ag: Agent, everything: bool = False) -> None:
    """Give back the movements ``ag``'s rear has left by more than 0.2 m; with
    ``everything`` (the agent leaves the simulation) every reservation and request."""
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


def time_to_clear(ag: Agent, dist: float) -> float:
    """Time (s) for ``ag`` to cover ``dist`` (m) accelerating at ``a_max`` up to a cruise
    speed (at least 8 m/s for vehicles, the walking speed for pedestrians)."""
    a, v = ag.kin.a_max, max(ag.v, 0.0)
    vcap = max(v, 8.0 if ag.cls != "pedestrian" else ag.speed_factor)
    t_acc = (vcap - v) / a
    d_acc = 0.5 * (v + vcap) * t_acc
    if dist <= d_acc:
        return (-v + math.sqrt(v * v + 2 * a * dist)) / a
    return t_acc + (dist - d_acc) / vcap


def try_grant(ag: Agent, ev: ZoneEvent, t: float, gap: float, lead_speed: float) -> bool:
    """Request every movement of ``ev`` for ``ag`` at time ``t`` and reserve them all if
    allowed (see the module docstring). ``gap`` (m) and ``lead_speed`` (m/s) describe the
    nearest obstacle ahead, for the room behind the exit."""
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
            need = time_to_clear(ag, s_exit - (ag.s + ag.hl) + ag.size.length)
            if zone.green_left(key, t) + zone.clearance(key) < need and not dilemma:
                signal_ok = False
        elif dilemma:
            signal_ok = True
    # register / refresh the pending request
    for zone, key, _ in ev.chain:
        first_t = zone.pending[ag.uid].first_t if ag.uid in zone.pending else t
        zone.pending[ag.uid] = Request(first_t, key, signal_ok, t)
    if not signal_ok:
        return False
    t_req = ev.chain[0].zone.pending[ag.uid].first_t
    for zone, key, _ in ev.chain:
        for h_uid, h_key in zone.holders.items():
            if h_uid != ag.uid and zone.conflict(key, h_key):
                return False
        for p_uid, req in zone.pending.items():
            if (
                p_uid != ag.uid
                and req.signal_ok
                and req.last_t >= t - 0.15
                and (req.first_t, p_uid) < (t_req, ag.uid)
                and zone.conflict(key, req.key)
            ):
                return False
    # room behind the exit
    d_exit = ev.chain[-1].s_exit - (ag.s + ag.hl)
    need_room = d_exit + ag.size.length + ag.kin.s0
    if gap < need_room and lead_speed < 2.0:
        return False
    for zone, key, _ in ev.chain:
        zone.holders[ag.uid] = key
        zone.pending.pop(ag.uid, None)
    ag.grants.append(ev)
    return True
