"""Moving-object classification from tracked boxes and dynamic points.

A tracked object is moving in frame ``t`` when its box centre, with both centres expressed in the
vehicle frame of ``t`` (``inv(pose_t) @ pose_t+1 @ c_t+1``), moves in 2-D by more than its type's
threshold between ``t`` and ``t + 1``. The paper's thresholds are 1.4 m/s for vehicles and
0.8 m/s for pedestrians and cyclists, i.e. 0.14 m and 0.08 m per frame at 10 Hz. An object absent
from either frame is not moving. Points inside a moving box, enlarged by 0.4 m in length and in
width (not in height), are dynamic.

Sources: docs/decisions.md, "Moving objects" and "Dynamic points and mask".
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from dpocc.eogm.grid import GridSpec
from dpocc.sources.frame import Boxes, ObjectType

__all__ = [
    "DEFAULT_THRESHOLDS",
    "box_cells",
    "box_displacements",
    "moving_boxes",
    "parse_thresholds",
    "points_in_boxes",
]

DEFAULT_THRESHOLDS: dict[str, float | None] = {
    "vehicle": 0.14,  # 1.4 m/s at 10 Hz [paper]
    "pedestrian": 0.08,  # 0.8 m/s at 10 Hz [paper]
    "cyclist": 0.08,  # 0.8 m/s at 10 Hz [paper]
    "unknown": 0.08,  # [code]: unknown type uses the pedestrian/cyclist threshold
    "sign": None,  # signs never move
}
"""Per-frame centre displacement (metres) above which an object is moving; None: never."""


def parse_thresholds(cfg: Mapping[str, Any] | None) -> np.ndarray:
    """Turn a ``{type name: metres or None}`` mapping into a lookup by :class:`ObjectType`.

    Missing types take :data:`DEFAULT_THRESHOLDS`.

    Returns:
        ``(5,)`` float64 thresholds indexed by the ObjectType value; ``inf`` means never moving.

    Raises:
        ValueError: naming an unknown type or a negative / non-numeric threshold.
    """
    merged = dict(DEFAULT_THRESHOLDS)
    for key, value in dict(cfg or {}).items():
        name = str(key).lower()
        if name not in DEFAULT_THRESHOLDS:
            raise ValueError(
                f"eogm.moving_thresholds: unknown object type {key!r}; "
                f"expected one of {sorted(DEFAULT_THRESHOLDS)}"
            )
        if value is not None:
            try:
                value = float(value)
            except (TypeError, ValueError):
                raise ValueError(
                    f"eogm.moving_thresholds.{name} must be metres per frame or null, got {value!r}"
                ) from None
            if not value >= 0:
                raise ValueError(f"eogm.moving_thresholds.{name} must be >= 0, got {value}")
        merged[name] = value
    out = np.full(len(ObjectType), np.inf)
    for name, value in merged.items():
        out[ObjectType[name.upper()]] = np.inf if value is None else value
    return out


def box_displacements(
    boxes: Boxes,
    pose: np.ndarray,
    other: Boxes,
    other_pose: np.ndarray,
) -> np.ndarray:
    """2-D displacement of each box's centre between two frames, in the first frame.

    Args:
        boxes: boxes of frame ``t`` (vehicle frame of ``t``).
        pose: ``(4, 4)`` world_from_vehicle of frame ``t``.
        other: boxes of the other frame (its own vehicle frame).
        other_pose: ``(4, 4)`` world_from_vehicle of the other frame.

    Returns:
        ``(len(boxes),)`` float64 metres; NaN where the track is absent from ``other``.

    Raises:
        ValueError: when a track id occurs twice in one frame.
    """
    out = np.full(len(boxes), np.nan)
    if len(boxes) == 0 or len(other) == 0:
        return out
    for b, name in ((boxes, "first"), (other, "second")):
        ids, counts = np.unique(b.track_id, return_counts=True)
        if np.any(counts > 1):
            raise ValueError(
                f"track_id {str(ids[counts > 1][0])!r} occurs twice in the {name} frame"
            )
    order = np.argsort(other.track_id)
    sorted_ids = other.track_id[order]
    pos = np.searchsorted(sorted_ids, boxes.track_id)
    pos = np.clip(pos, 0, len(sorted_ids) - 1)
    found = sorted_ids[pos] == boxes.track_id
    if not np.any(found):
        return out
    rel = np.linalg.inv(np.asarray(pose, dtype=np.float64)) @ np.asarray(other_pose, np.float64)
    c_other = other.center[order[pos[found]]]
    c_in_t = c_other @ rel[:3, :3].T + rel[:3, 3]
    d = c_in_t[:, :2] - boxes.center[found, :2]
    out[found] = np.hypot(d[:, 0], d[:, 1])
    return out


def moving_boxes(
    boxes: Boxes,
    pose: np.ndarray,
    other: Boxes | None,
    other_pose: np.ndarray | None,
    thresholds: np.ndarray,
) -> np.ndarray:
    """Which boxes of a frame belong to moving objects.

    Args:
        boxes, pose: the frame's boxes and world_from_vehicle.
        other, other_pose: the neighbouring frame (normally ``t + 1``), or None when there is
            none (every object is then not moving).
        thresholds: ``(5,)`` metres per frame indexed by ObjectType (:func:`parse_thresholds`).

    Returns:
        ``(len(boxes),)`` bool.
    """
    if other is None or other_pose is None or len(boxes) == 0:
        return np.zeros(len(boxes), dtype=bool)
    d = box_displacements(boxes, pose, other, other_pose)
    types = np.clip(boxes.type.astype(np.int64), 0, len(thresholds) - 1)
    with np.errstate(invalid="ignore"):
        return np.nan_to_num(d, nan=-1.0) > thresholds[types]


def points_in_boxes(
    xyz: np.ndarray, boxes: Boxes, select: np.ndarray | None = None, enlarge: float = 0.4
) -> np.ndarray:
    """Points inside any of the selected boxes, each enlarged in length and width.

    Args:
        xyz: ``(N, 3)`` points, metres, in the boxes' frame.
        boxes: the boxes (centre, size = length, width, height; heading about z).
        select: ``(len(boxes),)`` bool, the boxes to test (default: all).
        enlarge: metres added to the length and to the width (0.4 m [code]); the height is
            not enlarged.

    Returns:
        ``(N,)`` bool.
    """
    xyz = np.asarray(xyz)
    inside = np.zeros(len(xyz), dtype=bool)
    idx = np.arange(len(boxes)) if select is None else np.flatnonzero(select)
    if len(idx) == 0 or len(xyz) == 0:
        return inside
    x, y, z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    for k in idx:
        cx, cy, cz = boxes.center[k]
        half_l = 0.5 * (boxes.size[k, 0] + enlarge)
        half_w = 0.5 * (boxes.size[k, 1] + enlarge)
        half_h = 0.5 * boxes.size[k, 2]
        radius = float(np.hypot(half_l, half_w))
        cand = np.flatnonzero((np.abs(x - cx) <= radius) & (np.abs(y - cy) <= radius))
        if len(cand) == 0:
            continue
        dx = x[cand] - cx
        dy = y[cand] - cy
        c, s = np.cos(boxes.heading[k]), np.sin(boxes.heading[k])
        along = c * dx + s * dy
        across = -s * dx + c * dy
        ok = (
            (np.abs(along) <= half_l)
            & (np.abs(across) <= half_w)
            & (np.abs(z[cand] - cz) <= half_h)
        )
        inside[cand[ok]] = True
    return inside


def box_cells(
    grid: GridSpec, boxes: Boxes, select: np.ndarray | None = None, enlarge: float = 0.4
) -> np.ndarray:
    """Cells that may hold points of the selected boxes (a cheap superset for pre-filtering).

    Each box contributes the cells of the axis-aligned square around its centre whose half side
    is the enlarged box's half diagonal.

    Returns:
        ``(H, W)`` bool.
    """
    out = np.zeros(grid.shape, dtype=bool)
    idx = np.arange(len(boxes)) if select is None else np.flatnonzero(select)
    res = grid.resolution
    for k in idx:
        cx, cy = boxes.center[k, :2]
        radius = 0.5 * float(np.hypot(boxes.size[k, 0] + enlarge, boxes.size[k, 1] + enlarge))
        c0 = max(int(np.floor((cx - radius - grid.x_min) / res)), 0)
        c1 = min(int(np.floor((cx + radius - grid.x_min) / res)) + 1, grid.width)
        r0 = max(int(np.floor((cy - radius - grid.y_min) / res)), 0)
        r1 = min(int(np.floor((cy + radius - grid.y_min) / res)) + 1, grid.height)
        if c0 < c1 and r0 < r1:
            out[r0:r1, c0:c1] = True
    return out
