"""Spawning: drawing new agents and placing them on the lanes and sidewalks around the ego.

Densities are drawn once per segment (vehicles per km of lane, walkers and cyclists per km of
street). New agents appear on streets within ``active_radius_m`` of the ego, at least
``spawn_min_radius_m`` from it (0 while filling the neighbourhood before the first step),
away from intersections and clear of other agents. Every draw comes from the segment's
traffic generator, in a fixed order, so a segment is reproducible.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from dpocc.sources.sim.agents import (
    EGO_CENTER_OFFSET,
    EGO_SIZE,
    LONG_BODIES,
    PAINTS,
    VEHICLE_BODIES,
    Agent,
    BoxSize,
    Kinematics,
)
from dpocc.sources.sim.config import AgentsConfig
from dpocc.sources.sim.geometry import Pose
from dpocc.sources.sim.routes import LaneCursor, Route, WalkCursor
from dpocc.sources.sim.world import City, Street

__all__ = ["Spawner", "StreetSpan"]


class StreetSpan(NamedTuple):
    """The part of a street within some radius of a point.

    Attributes:
        street: the street.
        u_lo, u_hi: street coordinates of the span's ends, m.
    """

    street: Street
    u_lo: float
    u_hi: float


class _Traits(NamedTuple):
    """What a new agent is, drawn before it is placed (the :class:`Agent` fields)."""

    uid: int
    body: str
    size: BoxSize
    paint: int
    kin: Kinematics
    speed_factor: float
    rng: np.random.Generator


class Spawner:
    """Draws agents from the traffic generator ``rng`` (see the module docstring).

    Attributes:
        density: ``"vehicle"`` per km of lane, ``"pedestrian"`` per km of sidewalk and
            ``"cyclist"`` per km of street, drawn on construction.
    """

    def __init__(self, city: City, cfg: AgentsConfig, rng: np.random.Generator):
        self.city, self.cfg, self.rng = city, cfg, rng
        self.next_uid = 0
        self.density = {
            "vehicle": float(rng.uniform(*cfg.vehicle_density_per_km)),
            "pedestrian": float(rng.uniform(*cfg.pedestrian_density_per_km)),
            "cyclist": float(rng.uniform(*cfg.cyclist_density_per_km)),
        }

    # ---------------------------------------------------------------- drawing agents
    def _kinematics(self, cls: str) -> Kinematics:
        c = {
            "vehicle": self.cfg.vehicle,
            "cyclist": self.cfg.cyclist,
            "pedestrian": self.cfg.pedestrian,
        }[cls]
        return Kinematics(
            v_max=c.max_speed,
            a_max=c.max_accel,
            b_comf=c.comfortable_decel,
            b_max=c.max_decel,
            yaw_max=c.max_yaw_rate,
            a_lat=c.max_lateral_accel,
            headway=float(self.rng.uniform(*c.time_headway_s)),
            s0=c.min_gap,
        )

    def _traits(self, cls: str) -> _Traits:
        rng, cfg = self.rng, self.cfg
        uid = self.next_uid
        self.next_uid += 1
        # the ego draws (and discards) a vehicle's headway too, which keeps the streams as
        # they always were
        kin = self._kinematics("vehicle" if cls == "ego" else cls)
        sub = np.random.default_rng(rng.integers(2**63))
        if cls == "vehicle":
            long = rng.random() < cfg.vehicle.long_vehicle_fraction
            table = LONG_BODIES if long else VEHICLE_BODIES
            wts = np.array([b.weight for b in table])
            body = table[int(rng.choice(len(table), p=wts / wts.sum()))]
            size = BoxSize(
                float(rng.uniform(*body.length)),
                float(rng.uniform(*body.width)),
                float(rng.uniform(*body.height)),
            )
            name = body.name
            factor = float(rng.uniform(*cfg.vehicle.speed_factor))
        elif cls == "cyclist":
            name = "bicycle"
            size = BoxSize(
                float(rng.uniform(1.6, 1.9)),
                float(rng.uniform(0.6, 0.8)),
                float(rng.uniform(1.6, 1.85)),
            )
            factor = float(rng.uniform(*cfg.cyclist.speed))
        elif cls == "pedestrian":
            width = float(rng.uniform(0.5, 0.9))
            length = float(rng.uniform(0.5, 0.9))
            name, size = "person", BoxSize(length, width, float(rng.uniform(1.5, 1.9)))
            factor = float(rng.uniform(*cfg.pedestrian.speed))
        else:
            e = cfg.ego
            kin = Kinematics(
                v_max=cfg.vehicle.max_speed,
                a_max=e.max_accel,
                b_comf=e.comfortable_decel,
                b_max=e.max_decel,
                yaw_max=cfg.vehicle.max_yaw_rate,
                a_lat=cfg.vehicle.max_lateral_accel,
                headway=float(rng.uniform(*e.time_headway_s)),
                s0=e.min_gap,
            )
            name, size, factor = "ego", EGO_SIZE, float(rng.uniform(*e.speed_factor))
        return _Traits(uid, name, size, int(rng.choice(PAINTS)), kin, factor, sub)

    def ego(self) -> Agent:
        """The ego, spawned at step 0 at the world origin heading +x on the ``streets[0]``
        street with ``pos = 0``: in a random lane, or (``stationary_prob``, where the street
        has parking) parked for the whole segment."""
        city, cfg, rng = self.city, self.cfg, self.rng
        traits = self._traits("ego")
        st = city.streets[0][[s.pos for s in city.streets[0]].index(0.0)]
        stationary = rng.random() < cfg.ego.stationary_prob and st.parking
        if stationary:
            y = st.point(0.0, st.parking_v(-1))[1]
            return Agent(
                cls="ego",
                **traits._asdict(),
                route=None,
                static_pose=Pose(EGO_CENTER_OFFSET, float(y), 0.0),
                turn_weights=cfg.ego.turn_weights,
            )
        k = int(rng.integers(st.lanes))
        return Agent(
            cls="ego",
            **traits._asdict(),
            route=Route(0.5, LaneCursor(st.axis, st.index, 1, k, 0.0)),
            turn_weights=cfg.ego.turn_weights,
            s=EGO_CENTER_OFFSET,
            v=float(rng.uniform(0.0, 1.0)) * 8.0,
        )

    # ---------------------------------------------------------------- where
    def streets_near(self, center: np.ndarray, radius: float) -> list[StreetSpan]:
        """The spans of every street within ``radius`` (m) of ``center`` (world ``(2,)``, m)."""
        out = []
        for axis in (0, 1):
            for st in self.city.streets[axis]:
                lat = center[1] if axis == 0 else center[0]
                along = center[0] if axis == 0 else center[1]
                dlat = abs(lat - st.pos)
                if dlat < radius:
                    half = math.sqrt(radius * radius - dlat * dlat)
                    out.append(StreetSpan(st, along - half, along + half))
        return out

    def targets(self, center: np.ndarray) -> dict[str, int]:
        """How many agents of each class the neighbourhood of ``center`` should hold."""
        near = self.streets_near(center, self.cfg.active_radius_m)
        lane_km = sum(2 * sp.street.lanes * (sp.u_hi - sp.u_lo) for sp in near) / 1000.0
        street_km = sum(2 * (sp.u_hi - sp.u_lo) for sp in near) / 1000.0
        return {
            "vehicle": round(self.density["vehicle"] * lane_km),
            "pedestrian": round(self.density["pedestrian"] * street_km),
            "cyclist": round(self.density["cyclist"] * street_km / 2),
        }

    def _near_zone(self, st: Street, u: float, pad: float) -> bool:
        for c in self.city.streets[1 - st.axis]:
            if abs(u - c.pos) < c.hw + c.sw + pad:
                return True
        return False

    @staticmethod
    def _free(p, min_dist: float, positions: np.ndarray) -> bool:
        if len(positions) == 0:
            return True
        return bool(np.min(np.hypot(positions[:, 0] - p[0], positions[:, 1] - p[1])) >= min_dist)

    # ---------------------------------------------------------------- spawning
    def try_spawn(
        self,
        cls: str,
        center: np.ndarray,
        r_min: float,
        r_max: float,
        positions: np.ndarray,
        veh_mask: np.ndarray,
        initial: bool,
        step: int,
    ) -> Agent | None:
        """One attempt to place a new agent of class ``cls`` (not the ego) between ``r_min``
        and ``r_max`` (m) of ``center``, clear of the active agents at ``positions`` (``(n, 2)``
        box centres, m; ``veh_mask`` ``(n,)`` bool, True for those that are not pedestrians);
        ``initial`` while filling the neighbourhood before the first step (smaller
        clearances). Returns the new agent, spawned at global step ``step``, or None when the
        drawn place does not do."""
        rng = self.rng
        near = self.streets_near(center, r_max)
        if not near:
            return None
        st, u_lo, u_hi = near[int(rng.integers(len(near)))]
        u = float(rng.uniform(u_lo, u_hi))
        sigma = 1 if rng.random() < 0.5 else -1
        if cls in ("vehicle", "cyclist"):
            k = int(rng.integers(st.lanes)) if cls == "vehicle" else st.lanes - 1
            p = st.point(u, st.lane_v(sigma, k))
            d = float(np.hypot(p[0] - center[0], p[1] - center[1]))
            if d < r_min or d > r_max:
                return None
            if self._near_zone(st, u, 6.0 if initial else 12.0):
                return None
            clear = 9.0 if initial else 25.0
            if not self._free(p, clear, positions[veh_mask]):
                return None
            traits = self._traits(cls)
            v_des = traits.speed_factor * (st.speed_limit if cls == "vehicle" else 1.0)
            v0 = float(min(v_des, traits.kin.v_max)) * float(rng.uniform(0.4, 1.0))
            return Agent(
                cls=cls,
                **traits._asdict(),
                route=Route(0.5, LaneCursor(st.axis, st.index, sigma, k, u)),
                spawn_step=step,
                v=v0,
            )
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
            return None
        if not self._free(p, 1.3, positions[~veh_mask]):
            return None
        traits = self._traits("pedestrian")
        if standing:
            h = float(rng.uniform(-np.pi, np.pi))
            return Agent(
                cls="pedestrian",
                **traits._asdict(),
                route=None,
                static_pose=Pose(float(p[0]), float(p[1]), h),
                spawn_step=step,
            )
        v0 = float(traits.speed_factor * rng.uniform(0.5, 1.0))
        return Agent(
            cls="pedestrian",
            **traits._asdict(),
            route=Route(0.1, WalkCursor(st.axis, st.index, q, sigma, u)),
            spawn_step=step,
            v=v0,
        )
