"""Small planar geometry helpers: sampled paths, Bezier turns, oriented rectangles.

All coordinates are metres in the world frame (x east, y north, z up), headings radians
counter-clockwise from +x.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = [
    "PolylineTable",
    "Pose",
    "bezier_turn",
    "path_curvature",
    "rect_corners",
    "rects_overlap",
    "resample",
    "straight",
    "wrap_angle",
]

KAPPA = 0.5523
"""Cubic Bezier control-arm ratio that approximates a quarter circle."""


class Pose(NamedTuple):
    """A planar pose in the world frame; the fields are floats or arrays of one shape.

    Attributes:
        x, y: position, m.
        heading: rad, counter-clockwise from +x.
    """

    x: float | np.ndarray
    y: float | np.ndarray
    heading: float | np.ndarray


def wrap_angle(a):
    """Wrap angles to ``[-pi, pi)``."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def straight(p0, p1, ds: float) -> np.ndarray:
    """``(n, 2)`` points from ``p0`` to ``p1`` (both included) at most ``ds`` apart."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    n = max(2, int(np.ceil(np.linalg.norm(p1 - p0) / ds)) + 1)
    t = np.linspace(0.0, 1.0, n)[:, None]
    return p0 + t * (p1 - p0)


def bezier_turn(p0, h0: float, p3, h3: float, ds: float) -> np.ndarray:
    """A smooth turn from pose (``p0``, ``h0``) to pose (``p3``, ``h3``), ``(n, 2)`` points.

    The two headings' lines meet at a corner C; the cubic Bezier has control points
    ``p0 + KAPPA |C - p0| t0`` and ``p3 - KAPPA |p3 - C| t3`` (an elliptical quarter arc for a
    right angle). It is tangent to both headings, so paths stay C1 continuous.
    """
    p0, p3 = np.asarray(p0, float), np.asarray(p3, float)
    t0 = np.array([np.cos(h0), np.sin(h0)])
    t3 = np.array([np.cos(h3), np.sin(h3)])
    m = np.array([t0, t3]).T
    lam, mu = np.linalg.solve(m, p3 - p0)
    c1 = p0 + KAPPA * lam * t0
    c2 = p3 - KAPPA * mu * t3
    approx = lam + mu
    n = max(8, int(np.ceil(approx / ds * 1.5)) + 1)
    t = np.linspace(0.0, 1.0, 4 * n)[:, None]
    pts = ((1 - t) ** 3) * p0 + 3 * ((1 - t) ** 2) * t * c1 + 3 * (1 - t) * t**2 * c2 + t**3 * p3
    return resample(pts, ds)


def resample(pts: np.ndarray, ds: float) -> np.ndarray:
    """Resample a polyline ``(n, 2)`` to (nearly) uniform spacing <= ``ds``, keeping the ends."""
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(2, int(np.ceil(s[-1] / ds)) + 1)
    si = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(si, s, pts[:, 0]), np.interp(si, s, pts[:, 1])], axis=1)


def path_curvature(pts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Arc length ``s``, unwrapped heading and absolute curvature ``|kappa|`` (1/m) per point."""
    d = np.diff(pts, axis=0)
    seg = np.linalg.norm(d, axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    hseg = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    # vertex headings: mean of the adjacent segment headings (ends: the segment's)
    h = np.empty(len(pts))
    h[0], h[-1] = hseg[0], hseg[-1]
    h[1:-1] = 0.5 * (hseg[:-1] + hseg[1:])
    k = np.zeros(len(pts))
    if len(pts) > 2:
        dh = np.abs(np.diff(hseg))
        arm = 0.5 * (seg[:-1] + seg[1:])
        k[1:-1] = dh / np.maximum(arm, 1e-9)
        k[0], k[-1] = k[1], k[-2]
    return s, h, k


class PolylineTable:
    """Several sampled functions of one variable, concatenated, to interpolate many of them
    with a few numpy calls instead of one :func:`numpy.interp` call per function.

    Row ``r`` is sampled at ``xp[r]`` (``(n_r,)``, non-decreasing, ``n_r >= 1``, no NaN) with
    the values ``fields[name][r]`` (``(n_r,)``) of each named field. :meth:`interp` gives,
    bit for bit, what ``np.interp(x, xp[r], fields[name][r])`` gives.

    Args:
        xp: the rows' sample positions.
        fields: per field name, the rows' sample values.
    """

    def __init__(self, xp: list[np.ndarray], fields: dict[str, list[np.ndarray]]):
        lens = np.array([len(a) for a in xp], dtype=np.int64)
        self.stop = np.cumsum(lens)
        self.start = self.stop - lens
        self.xp = np.concatenate(xp) if len(xp) else np.zeros(0)
        self._rows = fields
        self._fields: dict[str, np.ndarray] = {}  # concatenated when first asked for
        # (row, x) in lexicographic order: numpy sorts and searches complex numbers that way
        self._keys = np.repeat(np.arange(len(lens), dtype=np.float64), lens) + 1j * self.xp

    def interp(self, rows, x, *names: str) -> tuple[np.ndarray, ...]:
        """The fields ``names`` at positions ``x`` of rows ``rows`` (ints; broadcast with
        ``x``), one array per name, shaped like the broadcast ``x``."""
        rows, x = np.broadcast_arrays(np.asarray(rows, dtype=np.int64), np.asarray(x, float))
        shape = x.shape
        rows, x = rows.ravel(), x.ravel()
        # numpy.interp's search: the j with xp[j] <= x < xp[j + 1] (-1 below the first sample)
        j = np.searchsorted(self._keys, rows + 1j * x, side="right") - 1
        lo, hi = self.start[rows], self.stop[rows] - 1
        below, at_end = j < lo, j >= hi
        j0 = np.clip(j, lo, np.maximum(hi - 1, lo))
        j1 = np.minimum(j0 + 1, hi)
        x0, x1 = self.xp[j0], self.xp[j1]
        exact = x == x0
        out = []
        with np.errstate(divide="ignore", invalid="ignore"):
            for name in names:
                fp = self._field(name)
                f0, f1 = fp[j0], fp[j1]
                slope = (f1 - f0) / (x1 - x0)
                # numpy.interp's formula, and its fallbacks where it gives NaN
                res = slope * (x - x0) + f0
                bad = np.isnan(res)
                if bad.any():
                    alt = slope * (x - x1) + f1
                    res = np.where(bad, np.where(np.isnan(alt) & (f0 == f1), f0, alt), res)
                res = np.where(exact, f0, res)
                res = np.where(below, fp[lo], np.where(at_end, fp[hi], res))
                out.append(res.reshape(shape))
        return tuple(out)

    def _field(self, name: str) -> np.ndarray:
        if name not in self._fields:
            rows = self._rows[name]
            self._fields[name] = np.concatenate(rows) if len(rows) else np.zeros(0)
        return self._fields[name]


def rect_corners(cx, cy, heading, length, width) -> np.ndarray:
    """``(..., 4, 2)`` corners of oriented rectangles (counter-clockwise)."""
    cx, cy, heading = np.asarray(cx, float), np.asarray(cy, float), np.asarray(heading, float)
    hl, hw = np.asarray(length, float) / 2, np.asarray(width, float) / 2
    c, s = np.cos(heading), np.sin(heading)
    lx = np.stack([hl, -hl, -hl, hl], axis=-1)
    ly = np.stack([hw, hw, -hw, -hw], axis=-1)
    x = cx[..., None] + c[..., None] * lx - s[..., None] * ly
    y = cy[..., None] + s[..., None] * lx + c[..., None] * ly
    return np.stack([x, y], axis=-1)


def rects_overlap(a: np.ndarray, b: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """Separating-axis test for pairs of convex quadrilaterals.

    Args:
        a, b: ``(n, 4, 2)`` corners.
        margin: the rectangles must be at least this far apart (along some axis) to count as
            not overlapping.

    Returns:
        ``(n,)`` bool, True where the pair overlaps.
    """
    overlap = np.ones(len(a), dtype=bool)
    for poly in (a, b):
        edges = np.roll(poly, -1, axis=1) - poly
        normals = np.stack([-edges[..., 1], edges[..., 0]], axis=-1)
        normals /= np.linalg.norm(normals, axis=-1, keepdims=True) + 1e-12
        for k in range(4):
            n = normals[:, k][:, None, :]
            pa = np.sum(a * n, axis=-1)
            pb = np.sum(b * n, axis=-1)
            sep = (pa.min(1) - margin >= pb.max(1)) | (pb.min(1) - margin >= pa.max(1))
            overlap &= ~sep
    return overlap
