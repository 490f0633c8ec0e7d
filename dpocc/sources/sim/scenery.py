"""Static scenery along the ego's path: buildings, walls, fences, hedges, trees, poles,
traffic signals, signs (labelled SIGN) and parked cars (labelled VEHICLE, never moving).

Everything is generated per block, street segment or intersection from its own seeded
generator, so a piece of the city looks the same whatever else is generated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dpocc.sources.frame import ObjectType
from dpocc.sources.sim.agents import VEHICLE_BODIES
from dpocc.sources.sim.primitives import PrimitiveBuilder, Primitives, vehicle_parts
from dpocc.sources.sim.world import FURNITURE, City, Street

__all__ = ["StaticObject", "StaticScene", "build_scenery"]

FACADES = ("facade_dark", "facade", "facade_light", "facade_bright")


@dataclass
class StaticObject:
    """A labelled object that never moves (world frame)."""

    type: int
    track_id: str
    center: tuple[float, float, float]
    size: tuple[float, float, float]
    heading: float


@dataclass
class StaticScene:
    prims: Primitives
    objects: list[StaticObject]


def _near(rect, pts, radius) -> bool:
    x0, x1, y0, y1 = rect
    dx = np.maximum(np.maximum(x0 - pts[:, 0], 0), pts[:, 0] - x1)
    dy = np.maximum(np.maximum(y0 - pts[:, 1], 0), pts[:, 1] - y1)
    return bool(np.min(np.hypot(dx, dy)) < radius)


class _Builder:
    def __init__(self, city: City):
        self.city = city
        self.pb = PrimitiveBuilder()
        self.objects: list[StaticObject] = []
        self.g = city.ground

    def z(self, x, y, raised=True):
        z = float(self.g.height(np.float64(x), np.float64(y)))
        return z + (self.g.curb_height if raised else 0.0)

    def label(self, typ, prefix, center, size, heading) -> int:
        idx = len(self.objects)
        self.objects.append(StaticObject(int(typ), f"{prefix}-{idx:05d}", center, size, heading))
        return idx


def _block(b: _Builder, i: int, j: int, rng: np.random.Generator, style: str):
    city = b.city
    sx0, sx1 = city.streets[1][i], city.streets[1][i + 1]
    sy0, sy1 = city.streets[0][j], city.streets[0][j + 1]
    lx0, lx1 = sx0.pos + sx0.hw + sx0.sw, sx1.pos - sx1.hw - sx1.sw
    ly0, ly1 = sy0.pos + sy0.hw + sy0.sw, sy1.pos - sy1.hw - sy1.sw
    if lx1 - lx0 < 10 or ly1 - ly0 < 10:
        return
    # four sides: (start point, along unit, inward unit, length)
    sides = [
        ((lx0, ly0), (1, 0), (0, 1), lx1 - lx0),
        ((lx1, ly1), (-1, 0), (0, -1), lx1 - lx0),
        ((lx0, ly1), (0, -1), (1, 0), ly1 - ly0),
        ((lx1, ly0), (0, 1), (-1, 0), ly1 - ly0),
    ]
    half_depth = 0.5 * min(lx1 - lx0, ly1 - ly0)
    params = {
        "downtown": ((0, 1.0), (10, 35), (0, 2), (12, 30), (10, 45)),
        "residential": ((4, 8), (8, 14), (3, 8), (8, 12), (5, 9)),
        "industrial": ((3, 10), (25, 60), (5, 15), (20, 40), (6, 12)),
        "park": ((8, 15), (8, 15), (30, 80), (6, 10), (3, 5)),
    }[style]
    setback_r, width_r, gap_r, depth_r, height_r = params
    for (px, py), (ax, ay), (nx, ny), length in sides:
        setback = float(rng.uniform(*setback_r))
        u = float(rng.uniform(0, 4))
        while u < length - 4:
            wdt = min(float(rng.uniform(*width_r)), length - u)
            depth = min(float(rng.uniform(*depth_r)), half_depth - setback)
            if depth > 3 and wdt > 3:
                h = float(rng.uniform(*height_r))
                cx = px + ax * (u + wdt / 2) + nx * (setback + depth / 2)
                cy = py + ay * (u + wdt / 2) + ny * (setback + depth / 2)
                yaw = math.atan2(ay, ax)
                z0 = b.z(cx, cy) - 0.5
                b.pb.add_box(
                    cx, cy, yaw, wdt, depth, z0, z0 + 0.5 + h, FACADES[int(rng.integers(4))]
                )
            gap = float(rng.uniform(*gap_r)) if (style != "downtown" or rng.random() < 0.3) else 0.0
            u += wdt + gap
        # boundary: hedges/fences (residential, park) or walls (industrial)
        if style in ("residential", "industrial", "park"):
            u = 0.0
            while u < length:
                seg = min(float(rng.uniform(6, 20)), length - u)
                if style == "industrial":
                    thick, hgt, m, p = 0.3, float(rng.uniform(2.0, 3.0)), "wall", 1.0
                elif style == "park" or rng.random() < 0.5:
                    thick, hgt, m, p = 0.06, float(rng.uniform(1.0, 1.8)), "fence", 0.5
                else:
                    thick, hgt, m, p = 0.7, float(rng.uniform(0.8, 1.6)), "foliage", 0.75
                cx = px + ax * (u + seg / 2) + nx * (0.2 + thick / 2)
                cy = py + ay * (u + seg / 2) + ny * (0.2 + thick / 2)
                z0 = b.z(cx, cy) - 0.1
                b.pb.add_box(
                    cx, cy, math.atan2(ay, ax), seg, thick, z0, z0 + 0.1 + hgt, m, hit_prob=p
                )
                u += seg + float(rng.uniform(3, 5))
    if style in ("park", "residential"):
        n = int(rng.poisson((lx1 - lx0) * (ly1 - ly0) / (250 if style == "park" else 900)))
        for _ in range(n):
            x, y = float(rng.uniform(lx0 + 2, lx1 - 2)), float(rng.uniform(ly0 + 2, ly1 - 2))
            _tree(b, x, y, rng, crown_min=2.5)


def _tree(b: _Builder, x, y, rng, crown_min=4.2):
    z = b.z(x, y)
    r = float(rng.uniform(1.5, 3.2))
    bottom = crown_min + float(rng.uniform(0, 1.5))
    top = bottom + float(rng.uniform(1.6, 2.4)) * r
    b.pb.add_cyl(x, y, float(rng.uniform(0.12, 0.25)), z - 0.1, z + bottom + 0.5, "bark")
    b.pb.add_ell(x, y, r, z + bottom, z + top, "foliage", hit_prob=0.8)


def _street_segment(
    b: _Builder, st: Street, c0: Street, c1: Street, rng, tree_prob, park_occ, sign_rate
):
    """Furniture on both sidewalks and parked cars on both sides of a street between two
    cross streets."""
    u0 = c0.pos + c0.hw + c0.sw
    u1 = c1.pos - c1.hw - c1.sw
    if u1 - u0 < 6:
        return
    for q in (1, -1):
        lat = st.side_lateral(q, FURNITURE)
        used: list[float] = []

        def free(u, d=1.6, used=used):
            return all(abs(u - w) > d for w in used)

        def at(u, lat=lat):
            return (u, lat) if st.axis == 0 else (lat, u)

        # lamps
        u = u0 + float(rng.uniform(3, 12))
        while u < u1 - 2:
            x, y = at(u)
            z = b.z(x, y)
            h = float(rng.uniform(7, 9))
            b.pb.add_cyl(x, y, 0.12, z - 0.1, z + h, "metal")
            arm = 1.8
            ax, ay = (0.0, -q * arm / 2) if st.axis == 0 else (-q * arm / 2, 0.0)
            b.pb.add_box(
                x + ax,
                y + ay,
                0.0 if st.axis == 1 else math.pi / 2,
                arm,
                0.25,
                z + h - 0.3,
                z + h,
                "metal",
            )
            used.append(u)
            u += float(rng.uniform(25, 35))
        # trees
        if rng.random() < tree_prob:
            u = u0 + float(rng.uniform(2, 8))
            while u < u1 - 2:
                if free(u, 2.0):
                    x, y = at(u)
                    _tree(b, x, y, rng)
                    used.append(u)
                u += float(rng.uniform(7, 14))
        # signs (labelled SIGN: the board; its post is unlabelled scenery)
        for _ in range(int(rng.poisson(sign_rate * (u1 - u0) / 100.0))):
            u = float(rng.uniform(u0 + 2, u1 - 2))
            if not free(u):
                continue
            used.append(u)
            x, y = at(u)
            z = b.z(x, y)
            bw, bh = float(rng.uniform(0.6, 0.9)), float(rng.uniform(0.6, 0.9))
            zc = z + float(rng.uniform(2.1, 2.6)) + bh / 2
            b.pb.add_cyl(x, y, 0.04, z - 0.1, zc + bh / 2 + 0.1, "metal")
            # the board faces the traffic on its side, 0.12 m towards the road from the post
            off = -q * 0.12
            bx, by = (x, y + off) if st.axis == 0 else (x + off, y)
            yaw = 0.0 if st.axis == 0 else math.pi / 2
            obj = b.label(ObjectType.SIGN, "sign", (bx, by, zc), (bw, 0.05, bh), yaw)
            b.pb.add_box(bx, by, yaw, bw, 0.05, zc - bh / 2, zc + bh / 2, "sign", obj=obj)
        # bins
        for _ in range(int(rng.poisson(0.6 * (u1 - u0) / 100.0))):
            u = float(rng.uniform(u0 + 2, u1 - 2))
            if free(u):
                used.append(u)
                x, y = at(u)
                z = b.z(x, y)
                b.pb.add_cyl(x, y, 0.3, z - 0.05, z + 1.0, "paint_dark")
        # parked cars
        if st.parking:
            v = st.parking_v(q)
            heading = st.heading(-q)  # cars face the traffic of their side
            u = u0 + 8.0 + float(rng.uniform(0, 3))
            while u < u1 - 14.0:
                body = VEHICLE_BODIES[int(rng.choice(3, p=[0.55, 0.35, 0.10]))]
                L = float(rng.uniform(*body.length))
                W = min(float(rng.uniform(*body.width)), st.parking_w - 0.3)
                H = float(rng.uniform(*body.height))
                if rng.random() < park_occ:
                    jitter = float(rng.uniform(-0.12, 0.12))
                    p = st.point(u + L / 2, v + jitter)
                    x, y = float(p[0]), float(p[1])
                    hd = heading + float(rng.uniform(-0.03, 0.03))
                    z = b.z(x, y, raised=False)
                    obj = b.label(ObjectType.VEHICLE, "parked", (x, y, z + H / 2), (L, W, H), hd)
                    b.pb.add_parts(
                        vehicle_parts(L, W, H, body.name, int(rng.choice([7, 8, 9]))),
                        x,
                        y,
                        hd,
                        z,
                        obj=obj,
                    )
                u += L + float(rng.uniform(1.0, 2.5))


def _signal_poles(b: _Builder, sx: Street, sy: Street):
    for qx in (1, -1):
        for qy in (1, -1):
            x = sx.pos + qx * (sx.hw + FURNITURE)
            y = sy.pos + qy * (sy.hw + FURNITURE)
            z = b.z(x, y)
            b.pb.add_cyl(x, y, 0.15, z - 0.1, z + 6.2, "metal")
            b.pb.add_box(x, y, 0.0, 0.3, 0.3, z + 2.3, z + 2.9, "paint_dark")  # ped signal
            # mast arm over the approach that arrives at this corner on its right
            arm = min(sy.lanes * sy.lane_w + 1.0, 9.0)
            cy_ = y - qy * (arm / 2)
            b.pb.add_box(x, cy_, math.pi / 2, arm, 0.2, z + 5.6, z + 5.85, "metal")
            b.pb.add_box(x, y - qy * arm * 0.8, 0.0, 0.35, 0.35, z + 4.6, z + 5.6, "paint_dark")


def build_scenery(
    city: City,
    path_xy: np.ndarray,
    entropy: tuple,
    radius: float,
    style_weights: dict,
    parking_occupancy,
) -> StaticScene:
    """Scenery within ``radius`` of the points ``path_xy`` ``(n, 2)`` (the ego's path)."""
    b = _Builder(city)
    styles = list(style_weights)
    wts = np.array([style_weights[s] for s in styles], dtype=float)
    wts = wts / wts.sum()
    sx, sy = city.streets[1], city.streets[0]
    for i in range(len(sx) - 1):
        for j in range(len(sy) - 1):
            rect = (
                sx[i].pos + sx[i].hw,
                sx[i + 1].pos - sx[i + 1].hw,
                sy[j].pos + sy[j].hw,
                sy[j + 1].pos - sy[j + 1].hw,
            )
            if not _near(rect, path_xy, radius):
                continue
            rng = np.random.default_rng(np.random.SeedSequence([*entropy, 11, i, j]))
            style = styles[int(rng.choice(len(styles), p=wts))]
            _block(b, i, j, rng, style)
    tree_p = {"downtown": 0.4, "residential": 0.85, "industrial": 0.2, "park": 0.9}
    for axis in (0, 1):
        st_list, cross = city.streets[axis], city.streets[1 - axis]
        for k, st in enumerate(st_list):
            for c in range(len(cross) - 1):
                c0, c1 = cross[c], cross[c + 1]
                if axis == 0:
                    rect = (c0.pos, c1.pos, st.pos - st.hw - st.sw, st.pos + st.hw + st.sw)
                else:
                    rect = (st.pos - st.hw - st.sw, st.pos + st.hw + st.sw, c0.pos, c1.pos)
                if not _near(rect, path_xy, radius):
                    continue
                rng = np.random.default_rng(np.random.SeedSequence([*entropy, 12, axis, k, c]))
                style = styles[int(rng.choice(len(styles), p=wts))]
                occ = float(rng.uniform(*parking_occupancy))
                _street_segment(
                    b, st, c0, c1, rng, tree_p[style], occ, 1.5 if style == "downtown" else 0.8
                )
    for stx in sx:
        for sty in sy:
            rect = (stx.pos - 1, stx.pos + 1, sty.pos - 1, sty.pos + 1)
            if _near(rect, path_xy, radius):
                _signal_poles(b, stx, sty)
    return StaticScene(b.pb.build(), b.objects)
