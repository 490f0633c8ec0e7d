"""Traffic: vehicles, cyclists, pedestrians and the ego on the city's lanes and sidewalks.

Every agent follows a *route* (``routes.py``), a sampled centre path built lazily piece by
piece (lane -> intersection movement -> lane ..., or sidewalk -> corner square -> crosswalk ->
...), and moves along it with one degree of freedom: arc length ``s``, speed ``v``,
acceleration ``a`` (``agents.py``).

* Longitudinal control (``control.py``) is the intelligent driver model (IDM) against the
  nearest obstacle in the agent's corridor (any agent whose footprint the front of the agent
  would touch along its path), stop lines of zones it holds no reservation for, and a curve
  speed limit ``min(sqrt(a_lat / kappa), yaw_max / kappa)`` looked ahead with the planning
  deceleration. Accelerations are clipped to ``[-max_decel, max_accel]`` and speeds to
  ``[0, max_speed]``.
* Crossing conflicts are resolved by zones (``world.Zone``, ``reservations.py``): before
  entering an intersection or a corner square an agent must hold a reservation for its
  movement (and, for a pedestrian crossing, for the whole square -> crosswalk -> square chain,
  so it never waits in the road).
* Agents live within ``active_radius_m`` of the ego; new ones appear at least
  ``spawn_min_radius_m`` away (``spawning.py``), so nothing pops in or out within LiDAR range.

Time ``t`` is seconds from the first frame (warm-up steps have ``t < 0``); the step is
:data:`~dpocc.sources.sim.agents.DT` = 0.1 s.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from dpocc.sources.sim.agents import DT, Agent, Trajectory
from dpocc.sources.sim.config import AgentsConfig
from dpocc.sources.sim.control import RouteAhead, acceleration, look_ahead, perceive
from dpocc.sources.sim.reservations import next_event, release
from dpocc.sources.sim.routes import Planner, route_table
from dpocc.sources.sim.spawning import Spawner
from dpocc.sources.sim.world import City

__all__ = ["SimulatedTraffic", "TrafficSim", "simulate_traffic"]

CLASSES = ("vehicle", "cyclist", "pedestrian")
"""The classes spawned to keep their densities, in spawning order."""


class TrafficSim:
    """Steps all agents (see the module docstring); the neighbourhood of the ego is filled on
    construction.

    Args:
        city: the segment's city.
        cfg: traffic settings.
        entropy: the segment's seed entropy (the traffic generator is
            ``SeedSequence([*entropy, 2])``).
        warmup_steps: steps before the first frame (global step ``warmup_steps`` is ``t = 0``).

    Attributes:
        spawner: draws and places new agents (it owns the traffic generator).
        planner: extends the agents' routes.
        agents: every agent that ever existed, in spawn order.
        active: the agents simulated now (the ego first).
        ego: the ego.
        target: how many agents of each class the ego's neighbourhood should hold (updated
            every 5 steps).
        step_idx: the global step :meth:`step` simulates next.
    """

    def __init__(self, city: City, cfg: AgentsConfig, entropy: tuple, warmup_steps: int):
        self.cfg = cfg
        self.warmup_steps = warmup_steps
        rng = np.random.default_rng(np.random.SeedSequence([*entropy, 2]))
        self.spawner = Spawner(city, cfg, rng)
        self.planner = Planner(city)
        self.agents: list[Agent] = []
        self.active: list[Agent] = []
        self.step_idx = 0
        self.ego = self.spawner.ego()
        self._admit(self.ego)
        center = self._ego_xy()
        self.target = self.spawner.targets(center)
        occupied = _Occupied(self.active, positions(self.active))
        for cls in CLASSES:
            n_ok, tries = 0, 0
            while n_ok < self.target[cls] and tries < self.target[cls] * 6 + 10:
                tries += 1
                ag = self.spawner.try_spawn(
                    cls,
                    center,
                    0.0,
                    cfg.active_radius_m,
                    occupied.xy,
                    occupied.vehicle,
                    initial=True,
                    step=0,
                )
                if ag is not None:
                    self._admit(ag)
                    occupied.add(ag)
                    n_ok += 1
        self._clamp_initial_speeds()

    def _admit(self, ag: Agent) -> None:
        """Plan the first 120 m of a new agent's route and make it active."""
        if ag.route is not None:
            self.planner.extend(ag, ag.s + 120.0)
        self.agents.append(ag)
        self.active.append(ag)

    def _ego_xy(self) -> np.ndarray:
        return np.array(self.ego.xy())

    def _clamp_initial_speeds(self) -> None:
        """Slow the initial agents so each can stop comfortably before its obstacle and the
        next zone it holds no reservation for."""
        gaps = perceive(self.active).gap
        for ag, g in zip(self.active, gaps, strict=True):
            if ag.route is None:
                continue
            ag.v = float(min(ag.v, math.sqrt(2 * ag.kin.b_comf * max(g - ag.kin.s0, 0.0))))
            ev = next_event(ag)
            if ev is not None:
                d = ev.s_entry - (ag.s + ag.hl)
                ag.v = float(min(ag.v, math.sqrt(2 * ag.kin.b_comf * max(d - 1.0, 0.0))))

    def step(self) -> None:
        """Record every active agent's state at the current step, then advance it by ``DT``:
        cull the far and the finished, spawn towards the densities, plan, perceive, control
        (in uid order) and integrate."""
        n = self.step_idx
        t = (n - self.warmup_steps) * DT
        cfg = self.cfg
        center = self._ego_xy()
        # cull
        keep, kept_xy = [], []
        for ag, (x, y) in zip(self.active, positions(self.active), strict=True):
            if ag is self.ego:
                keep.append(ag)
                kept_xy.append((x, y))
                continue
            gone = math.hypot(x - center[0], y - center[1]) > cfg.active_radius_m + 5.0
            if ag.route is not None and ag.route.done and ag.s >= ag.route.length - 1.0:
                gone = True
            if gone:
                release(ag, everything=True)
            else:
                keep.append(ag)
                kept_xy.append((x, y))
        self.active = keep
        occupied = _Occupied(keep, np.array(kept_xy).reshape(-1, 2))
        # spawn to keep the densities
        counts = dict.fromkeys(CLASSES, 0)
        for ag in self.active:
            if ag.cls in counts:
                counts[ag.cls] += 1
        if n % 5 == 0:
            self.target = self.spawner.targets(center)
        for cls in CLASSES:
            for _ in range(8):
                if counts[cls] >= self.target[cls]:
                    break
                ag = self.spawner.try_spawn(
                    cls,
                    center,
                    cfg.spawn_min_radius_m,
                    cfg.active_radius_m,
                    occupied.xy,
                    occupied.vehicle,
                    initial=False,
                    step=n,
                )
                if ag is not None:
                    self._admit(ag)
                    occupied.add(ag)
                    counts[cls] += 1
        agents = self.active
        for ag in agents:
            if ag.route is not None:
                if ag.route.length < ag.s + 90.0 and not ag.route.done:
                    self.planner.extend(ag, ag.s + 150.0)
                release(ag)
        routed = [ag for ag in agents if ag.route is not None]
        table = route_table([ag.route for ag in routed])
        seen = perceive(agents, table)
        ahead = look_ahead(routed, table)
        row = {ag.uid: j for j, ag in enumerate(routed)}
        acc = np.zeros(len(agents))
        for i in sorted(range(len(agents)), key=lambda k: agents[k].uid):
            ag = agents[i]
            if ag.route is None:
                continue
            j = row[ag.uid]
            here = RouteAhead(float(ahead.street_limit[j]), float(ahead.curve_accel[j]))
            acc[i] = acceleration(ag, t, float(seen.gap[i]), float(seen.lead_speed[i]), here, cfg)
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


def positions(agents: list[Agent]) -> np.ndarray:
    """``(n, 2)`` current box-centre positions (m, world) of ``agents``: ``Agent.xy()`` of
    each, with one batch of interpolations over the routes."""
    xy = np.zeros((len(agents), 2))
    routed = [i for i, ag in enumerate(agents) if ag.route is not None]
    for i, ag in enumerate(agents):
        if ag.route is None:
            xy[i] = ag.static_pose.x, ag.static_pose.y
    if routed:
        table = route_table([agents[i].route for i in routed])
        s = [agents[i].s for i in routed]
        xy[routed, 0], xy[routed, 1] = table.interp(np.arange(len(routed)), s, "x", "y")
    return xy


class _Occupied:
    """Where the active agents are while new ones are spawned (nobody moves then).

    Attributes:
        xy: ``(n, 2)`` box-centre positions, m.
        vehicle: ``(n,)`` bool, the agent is not a pedestrian.
    """

    def __init__(self, agents: list[Agent], xy: np.ndarray):
        self.xy = xy
        self.vehicle = np.array([ag.cls != "pedestrian" for ag in agents], dtype=bool)

    def add(self, ag: Agent) -> None:
        self.xy = np.concatenate([self.xy, [ag.xy()]])
        self.vehicle = np.append(self.vehicle, ag.cls != "pedestrian")


class SimulatedTraffic(NamedTuple):
    """:func:`simulate_traffic`'s result.

    Attributes:
        trajectories: every agent's but the ego's, in spawn order.
        ego: the ego's trajectory.
        warmup_steps: the warm-up length in steps; global step ``warmup_steps + k`` is frame
            ``k``'s time.
    """

    trajectories: list[Trajectory]
    ego: Trajectory
    warmup_steps: int


def simulate_traffic(
    city: City, cfg: AgentsConfig, entropy: tuple, frames: int
) -> SimulatedTraffic:
    """Run the traffic of a segment of ``frames`` frames.

    States are recorded at global steps ``0 .. warmup + frames + 1`` (one step past the last
    frame, so poses can be interpolated through the last frame's sweep).
    """
    warm = round(cfg.warmup_s / DT)
    sim = TrafficSim(city, cfg, entropy, warm)
    for _ in range(warm + frames + 2):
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
    return SimulatedTraffic(others, ego, warm)
