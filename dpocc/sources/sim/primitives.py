"""Ray-castable primitives: oriented boxes, vertical cylinders and ellipsoids.

Every solid in the world (buildings, poles, tree crowns, vehicles, pedestrians) is a union of
these. A primitive carries the index of the labelled object it belongs to (-1 for unlabelled
scenery), a material (reflectivity) and a hit probability (< 1 for porous things such as
fences and foliage: a ray passing through is stopped with that probability).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "BOX",
    "CYLINDER",
    "ELLIPSOID",
    "MATERIALS",
    "Part",
    "PrimitiveBuilder",
    "Primitives",
    "cyclist_parts",
    "pedestrian_parts",
    "vehicle_parts",
]

BOX, CYLINDER, ELLIPSOID = 0, 1, 2

MATERIALS = {
    # name: (id, reflectivity); intensity = reflectivity * (1 + noise)
    "asphalt": (0, 0.07),
    "concrete": (1, 0.16),
    "facade_dark": (2, 0.12),
    "facade": (3, 0.22),
    "facade_light": (4, 0.32),
    "facade_bright": (5, 0.45),
    "foliage": (6, 0.35),
    "paint_dark": (7, 0.10),
    "paint": (8, 0.25),
    "paint_light": (9, 0.50),
    "glass": (10, 0.05),
    "person": (11, 0.30),
    "metal": (12, 0.25),
    "sign": (13, 0.90),
    "fence": (14, 0.30),
    "wall": (15, 0.22),
    "bark": (16, 0.18),
}
REFLECTIVITY = np.zeros(32, dtype=np.float32)
for _mid, _r in MATERIALS.values():
    REFLECTIVITY[_mid] = _r


def mat(name: str) -> int:
    return MATERIALS[name][0]


@dataclass
class Part:
    """A primitive in an object's local frame (x forward, y left, z up from the ground).

    ``hx, hy`` are half extents (boxes) or the horizontal radius in ``hx`` (cylinders,
    ellipsoids); ``z0, z1`` the vertical extent.
    """

    kind: int
    lx: float
    ly: float
    yaw: float
    hx: float
    hy: float
    z0: float
    z1: float
    material: int
    hit_prob: float = 1.0


class Primitives:
    """Columns of primitive parameters, world (or shifted world) frame.

    Attributes (all ``(n,)``): ``kind`` int8; ``cx, cy`` centre, m; ``yaw`` rad; ``hx, hy`` half
    extents / radius, m; ``z0, z1`` vertical extent, m; ``obj`` int32 labelled-object index or
    -1; ``material`` int16; ``hit_prob`` float32.
    """

    FIELDS = ("kind", "cx", "cy", "yaw", "hx", "hy", "z0", "z1", "obj", "material", "hit_prob")
    DTYPES = (
        np.int8,
        np.float64,
        np.float64,
        np.float64,
        np.float64,
        np.float64,
        np.float64,
        np.float64,
        np.int32,
        np.int16,
        np.float32,
    )

    def __init__(self, **cols):
        n = None
        for name, dt in zip(self.FIELDS, self.DTYPES, strict=True):
            v = np.asarray(cols.get(name, []), dtype=dt).ravel()
            setattr(self, name, v)
            if n is None:
                n = len(v)
            elif len(v) != n:
                raise ValueError(f"Primitives.{name} has {len(v)} rows, kind has {n}")

    def __len__(self) -> int:
        return len(self.kind)

    @classmethod
    def empty(cls) -> Primitives:
        return cls()

    @classmethod
    def concat(cls, items) -> Primitives:
        items = [p for p in items if len(p)]
        if not items:
            return cls()
        return cls(**{f: np.concatenate([getattr(p, f) for p in items]) for f in cls.FIELDS})

    def take(self, idx) -> Primitives:
        return Primitives(**{f: getattr(self, f)[idx] for f in self.FIELDS})

    @property
    def bound_radius(self) -> np.ndarray:
        """Horizontal bounding radius around ``(cx, cy)``, m."""
        return np.where(self.kind == BOX, np.hypot(self.hx, self.hy), self.hx)

    @classmethod
    def box(
        cls, cx, cy, yaw, length, width, z0, z1, obj=-1, material="facade", hit_prob=1.0
    ) -> Primitives:
        """One oriented box (``length`` along ``yaw``)."""
        return cls(
            kind=[BOX],
            cx=[cx],
            cy=[cy],
            yaw=[yaw],
            hx=[length / 2],
            hy=[width / 2],
            z0=[z0],
            z1=[z1],
            obj=[obj],
            material=[mat(material)],
            hit_prob=[hit_prob],
        )

    @classmethod
    def cylinder(cls, cx, cy, radius, z0, z1, obj=-1, material="metal", hit_prob=1.0) -> Primitives:
        return cls(
            kind=[CYLINDER],
            cx=[cx],
            cy=[cy],
            yaw=[0.0],
            hx=[radius],
            hy=[radius],
            z0=[z0],
            z1=[z1],
            obj=[obj],
            material=[mat(material)],
            hit_prob=[hit_prob],
        )

    @classmethod
    def ellipsoid(
        cls, cx, cy, radius, z0, z1, obj=-1, material="foliage", hit_prob=1.0
    ) -> Primitives:
        return cls(
            kind=[ELLIPSOID],
            cx=[cx],
            cy=[cy],
            yaw=[0.0],
            hx=[radius],
            hy=[radius],
            z0=[z0],
            z1=[z1],
            obj=[obj],
            material=[mat(material)],
            hit_prob=[hit_prob],
        )


class PrimitiveBuilder:
    """Accumulates primitives row by row (Python lists), then :meth:`build`."""

    def __init__(self):
        self.rows: list[tuple] = []

    def add(self, kind, cx, cy, yaw, hx, hy, z0, z1, obj=-1, material=3, hit_prob=1.0):
        self.rows.append((kind, cx, cy, yaw, hx, hy, z0, z1, obj, material, hit_prob))

    def add_box(self, cx, cy, yaw, length, width, z0, z1, material, obj=-1, hit_prob=1.0):
        self.add(BOX, cx, cy, yaw, length / 2, width / 2, z0, z1, obj, mat(material), hit_prob)

    def add_cyl(self, cx, cy, r, z0, z1, material, obj=-1, hit_prob=1.0):
        self.add(CYLINDER, cx, cy, 0.0, r, r, z0, z1, obj, mat(material), hit_prob)

    def add_ell(self, cx, cy, r, z0, z1, material, obj=-1, hit_prob=1.0):
        self.add(ELLIPSOID, cx, cy, 0.0, r, r, z0, z1, obj, mat(material), hit_prob)

    def add_parts(self, parts: list[Part], x, y, yaw, zbase, obj=-1):
        c, s = math.cos(yaw), math.sin(yaw)
        for p in parts:
            self.add(
                p.kind,
                x + c * p.lx - s * p.ly,
                y + s * p.lx + c * p.ly,
                yaw + p.yaw,
                p.hx,
                p.hy,
                zbase + p.z0,
                zbase + p.z1,
                obj,
                p.material,
                p.hit_prob,
            )

    def build(self) -> Primitives:
        if not self.rows:
            return Primitives()
        cols = list(zip(*self.rows, strict=True))
        return Primitives(**dict(zip(Primitives.FIELDS, cols, strict=True)))


def vehicle_parts(length: float, width: float, height: float, body: str, paint: int) -> list[Part]:
    """Parts of a vehicle whose label box is ``length x width x height`` centred at the origin
    (z from 0). ``body`` is one of sedan, suv, van, pickup, truck, bus."""
    hl, hw = length / 2, width / 2
    clearance = 0.18
    if body in ("bus", "van"):
        return [Part(BOX, 0, 0, 0, hl, hw, clearance, height, paint)]
    if body == "truck":
        cab = min(2.2, 0.3 * length)
        return [
            Part(BOX, hl - cab / 2, 0, 0, cab / 2, hw * 0.97, clearance, height * 0.78, paint),
            Part(BOX, -cab / 2, 0, 0, hl - cab / 2, hw, 0.9, height, mat("paint_light")),
            Part(BOX, -cab / 2, 0, 0, hl - cab / 2 - 0.3, hw * 0.8, clearance, 0.9, mat("metal")),
        ]
    if body == "pickup":
        cab_l = 0.4 * length
        return [
            Part(BOX, 0, 0, 0, hl, hw, clearance, 0.58 * height, paint),
            Part(
                BOX, 0.05 * length, 0, 0, cab_l / 2, hw * 0.92, 0.58 * height, height, mat("glass")
            ),
        ]
    shoulder = 0.55 if body == "sedan" else 0.58
    cab_l = (0.5 if body == "sedan" else 0.62) * length
    cab_x = -0.05 * length if body == "sedan" else -0.1 * length
    return [
        Part(BOX, 0, 0, 0, hl, hw, clearance, shoulder * height, paint),
        Part(BOX, cab_x, 0, 0, cab_l / 2, hw * 0.9, shoulder * height, height, mat("glass")),
    ]


def pedestrian_parts(width: float, height: float) -> list[Part]:
    """A walking person: legs+torso cylinder and a head ellipsoid inside a label box of
    footprint ``width`` (both sides) and ``height``."""
    r = min(0.28, 0.42 * width)
    head = 0.24
    return [
        Part(CYLINDER, 0, 0, 0, r, r, 0.0, height - head, mat("person")),
        Part(ELLIPSOID, 0, 0, 0, 0.11, 0.11, height - head, height, mat("person")),
    ]


def cyclist_parts(length: float, width: float, height: float) -> list[Part]:
    """A bicycle (sparse frame: porous box) with its rider (cylinder)."""
    return [
        Part(BOX, 0, 0, 0, length / 2 - 0.02, 0.05, 0.05, 1.0, mat("metal"), 0.45),
        Part(
            CYLINDER, -0.1, 0, 0, min(0.22, width / 2 - 0.05), 0, 0.85, height - 0.2, mat("person")
        ),
        Part(ELLIPSOID, -0.05, 0, 0, 0.11, 0.11, height - 0.22, height - 0.01, mat("person")),
    ]
