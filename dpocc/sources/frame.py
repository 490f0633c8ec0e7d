"""The `Frame` record shared by every sensor source, and range-image geometry.

Frames follow the Waymo Open Dataset conventions: the vehicle frame has x forward, y left, z up,
origin at the rear-axle centre on the ground; lengths are metres, angles radians, times
microseconds. A source (the simulator, the Waymo v2 reader) yields Frames; nothing downstream
knows which source made them. The range-image geometry is that of docs/decisions.md,
"Range image geometry".
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "Boxes",
    "Frame",
    "LidarCalibration",
    "ObjectType",
    "beam_inclinations_rows",
    "column_azimuths",
    "euler_to_rotation",
    "points_to_range_image",
    "range_image_to_points",
]


class ObjectType(enum.IntEnum):
    """Waymo's label type enum (``[LiDARBoxComponent].type``)."""

    UNKNOWN = 0
    VEHICLE = 1
    PEDESTRIAN = 2
    SIGN = 3
    CYCLIST = 4


@dataclass
class LidarCalibration:
    """Calibration of one LiDAR.

    Attributes:
        extrinsic: ``(4, 4)`` float64, lidar frame -> vehicle frame (row-major, like Waymo's
            ``extrinsic.transform``).
        beam_inclinations: ``(beams,)`` float64 radians, **ascending** (Waymo's order: the
            lowest beam first). Row 0 of a range image is the highest beam, i.e. the last value.
    """

    extrinsic: np.ndarray
    beam_inclinations: np.ndarray

    def __post_init__(self) -> None:
        self.extrinsic = np.asarray(self.extrinsic, dtype=np.float64).reshape(4, 4)
        self.beam_inclinations = np.asarray(self.beam_inclinations, dtype=np.float64).ravel()
        if np.any(np.diff(self.beam_inclinations) < 0):
            raise ValueError("beam_inclinations must be ascending (Waymo order, lowest beam first)")

    @property
    def sensor_position(self) -> np.ndarray:
        """``(3,)`` sensor origin in the vehicle frame, metres."""
        return self.extrinsic[:3, 3].copy()


@dataclass
class Boxes:
    """Labelled 3-D boxes of one frame, in the vehicle frame.

    Attributes:
        center: ``(N, 3)`` float64 box centres, metres.
        size: ``(N, 3)`` float64 length (along heading), width, height, metres.
        heading: ``(N,)`` float64 yaw of the length axis from the vehicle x axis, radians.
        type: ``(N,)`` int8 :class:`ObjectType` values.
        track_id: ``(N,)`` str, stable across the frames of a segment.
    """

    center: np.ndarray
    size: np.ndarray
    heading: np.ndarray
    type: np.ndarray
    track_id: np.ndarray

    def __post_init__(self) -> None:
        self.center = np.asarray(self.center, dtype=np.float64).reshape(-1, 3)
        self.size = np.asarray(self.size, dtype=np.float64).reshape(-1, 3)
        self.heading = np.asarray(self.heading, dtype=np.float64).ravel()
        self.type = np.asarray(self.type, dtype=np.int8).ravel()
        self.track_id = np.asarray(self.track_id, dtype=str).ravel()
        n = len(self.center)
        for name in ("size", "heading", "type", "track_id"):
            if len(getattr(self, name)) != n:
                rows = len(getattr(self, name))
                raise ValueError(f"Boxes.{name} has {rows} rows, center has {n}")

    @classmethod
    def empty(cls) -> Boxes:
        return cls(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros(0), np.zeros(0))

    def __len__(self) -> int:
        return len(self.center)


@dataclass
class Frame:
    """One LiDAR sweep with its pose and labels.

    At least one of ``range_image`` and ``points`` is set.

    Attributes:
        segment: segment (context) name.
        timestamp_micros: frame timestamp, microseconds.
        world_from_vehicle: ``(4, 4)`` float64 vehicle -> world pose of the frame.
        calibration: the TOP LiDAR's calibration.
        boxes: labelled boxes in the vehicle frame.
        range_image: ``(beams, columns, 4)`` float32 first return: range (m, <= 0 = no return),
            intensity, elongation, no-label-zone flag. Row 0 is the highest beam.
        range_image_pose: ``(beams, columns, 6)`` float32 per-pixel vehicle -> world pose at each
            pixel's firing time (roll, pitch, yaw rad; x, y, z m), or None when every pixel uses
            ``world_from_vehicle``.
        points: ``(N, 4)`` float32 x, y, z (m, vehicle frame), intensity; when None it is computed
            from the range image by :meth:`points_vehicle`.
    """

    segment: str
    timestamp_micros: int
    world_from_vehicle: np.ndarray
    calibration: LidarCalibration
    boxes: Boxes = field(default_factory=Boxes.empty)
    range_image: np.ndarray | None = None
    range_image_pose: np.ndarray | None = None
    points: np.ndarray | None = None

    def __post_init__(self) -> None:
        pose = np.asarray(self.world_from_vehicle, dtype=np.float64)
        self.world_from_vehicle = pose.reshape(4, 4)
        if self.range_image is None and self.points is None:
            raise ValueError("a Frame needs a range_image or points")
        if self.range_image is not None and (
            self.range_image.ndim != 3 or self.range_image.shape[-1] < 1
        ):
            raise ValueError(
                f"range_image must be (beams, columns, channels), got {self.range_image.shape}"
            )

    def points_vehicle(self) -> np.ndarray:
        """``(N, 4)`` float32 points (x, y, z, intensity) in the vehicle frame."""
        if self.points is not None:
            return self.points
        return range_image_to_points(
            self.range_image,
            self.calibration,
            pixel_pose=self.range_image_pose,
            world_from_vehicle=self.world_from_vehicle,
        )


def beam_inclinations_rows(calibration: LidarCalibration, beams: int) -> np.ndarray:
    """Inclination of each range-image row, ``(beams,)`` radians, row 0 the highest beam.

    Uses the calibration's per-beam values when their count matches ``beams``; otherwise
    ``beams`` rows spread uniformly between the lowest and highest values, row k (lowest first)
    at ``min + (k + 0.5) / beams * (max - min)`` (docs/decisions.md, "Range image geometry").
    """
    inc = calibration.beam_inclinations
    if len(inc) != beams:
        lo, hi = float(inc.min()), float(inc.max())
        inc = lo + (np.arange(beams) + 0.5) / beams * (hi - lo)
    return inc[::-1].copy()


def column_azimuths(extrinsic: np.ndarray, columns: int) -> np.ndarray:
    """Azimuth of each range-image column in the sensor frame, ``(columns,)`` radians.

    ``((W - c - 0.5) / W * 2 - 1) * pi - atan2(E[1, 0], E[0, 0])``: column 0 looks backwards
    (about +pi in the vehicle frame) and azimuth decreases with the column (docs/decisions.md,
    "Range image geometry").
    """
    e = np.asarray(extrinsic, dtype=np.float64)
    c = np.arange(columns, dtype=np.float64)
    return ((columns - c - 0.5) / columns * 2.0 - 1.0) * np.pi - np.arctan2(e[1, 0], e[0, 0])


def euler_to_rotation(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """``R = Rz(yaw) Ry(pitch) Rx(roll)`` for arrays of angles; returns ``(..., 3, 3)``."""
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    r = np.empty((*np.shape(roll), 3, 3), dtype=np.float64)
    r[..., 0, 0] = cy * cp
    r[..., 0, 1] = cy * sp * sr - sy * cr
    r[..., 0, 2] = cy * sp * cr + sy * sr
    r[..., 1, 0] = sy * cp
    r[..., 1, 1] = sy * sp * sr + cy * cr
    r[..., 1, 2] = sy * sp * cr - cy * sr
    r[..., 2, 0] = -sp
    r[..., 2, 1] = cp * sr
    r[..., 2, 2] = cp * cr
    return r


def range_image_to_points(
    range_image: np.ndarray,
    calibration: LidarCalibration,
    pixel_pose: np.ndarray | None = None,
    world_from_vehicle: np.ndarray | None = None,
    *,
    return_pixels: bool = False,
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Convert a range image to a point cloud in the vehicle frame.

    Args:
        range_image: ``(beams, columns, C)``; channel 0 range in metres (<= 0: no return),
            channel 1 intensity when ``C > 1``.
        calibration: the LiDAR's calibration.
        pixel_pose: optional ``(beams, columns, 6)`` per-pixel vehicle -> world pose (roll,
            pitch, yaw, x, y, z) at firing time; needs ``world_from_vehicle``, the frame pose,
            to bring the points back to the frame's vehicle frame.
        world_from_vehicle: ``(4, 4)`` frame pose, used with ``pixel_pose``.
        return_pixels: also return the ``(N, 2)`` int64 (row, column) of each point.

    Returns:
        ``(N, 4)`` float32 points: x, y, z in metres (vehicle frame) and intensity (0 when the
        image has no intensity channel), in row-major pixel order.
    """
    ri = np.asarray(range_image)
    if ri.ndim != 3:
        raise ValueError(f"range_image must be (beams, columns, channels), got shape {ri.shape}")
    beams, columns = ri.shape[:2]
    rng = ri[..., 0].astype(np.float64)
    rows, cols = np.nonzero(rng > 0)
    r = rng[rows, cols]
    inc = beam_inclinations_rows(calibration, beams)[rows]
    az = column_azimuths(calibration.extrinsic, columns)[cols]
    cos_inc = np.cos(inc)
    q = np.stack([r * np.cos(az) * cos_inc, r * np.sin(az) * cos_inc, r * np.sin(inc)], axis=-1)
    e = calibration.extrinsic
    xyz = q @ e[:3, :3].T + e[:3, 3]
    if pixel_pose is not None:
        if world_from_vehicle is None:
            raise ValueError("pixel_pose needs world_from_vehicle to return to the vehicle frame")
        pose = np.asarray(pixel_pose, dtype=np.float64)
        if pose.shape[:2] != (beams, columns) or pose.shape[-1] != 6:
            raise ValueError(
                f"pixel_pose must be ({beams}, {columns}, 6) to match the range image, "
                f"got {pose.shape}"
            )
        p = pose[rows, cols]
        rot = euler_to_rotation(p[:, 0], p[:, 1], p[:, 2])
        world = np.einsum("nij,nj->ni", rot, xyz) + p[:, 3:6]
        inv = np.linalg.inv(np.asarray(world_from_vehicle, dtype=np.float64))
        xyz = world @ inv[:3, :3].T + inv[:3, 3]
    intensity = ri[rows, cols, 1] if ri.shape[-1] > 1 else np.zeros(len(r))
    pts = np.concatenate([xyz, intensity[:, None]], axis=1).astype(np.float32)
    if return_pixels:
        return pts, np.stack([rows, cols], axis=1).astype(np.int64)
    return pts


def points_to_range_image(
    points: np.ndarray,
    calibration: LidarCalibration,
    beams: int,
    columns: int,
    pixel_pose: np.ndarray | None = None,
    world_from_vehicle: np.ndarray | None = None,
    *,
    iterations: int = 3,
) -> np.ndarray:
    """Project vehicle-frame points into a range image: the inverse of
    :func:`range_image_to_points`.

    Each point goes to the column whose azimuth is nearest and the row whose inclination is
    nearest; when several points land in one pixel the nearest wins. With ``pixel_pose`` the
    point is first moved to the vehicle pose of its column's firing time (found by fixed-point
    iteration, since the column depends on that pose).

    Args:
        points: ``(N, 3)`` or ``(N, 4)`` x, y, z (m, frame's vehicle frame) [, intensity].
        calibration: the LiDAR's calibration.
        beams, columns: range-image size.
        pixel_pose: optional ``(beams, columns, 6)`` per-pixel vehicle -> world pose (only
            the first row's poses are used: all beams of a column fire together).
        world_from_vehicle: ``(4, 4)`` frame pose, needed with ``pixel_pose``.
        iterations: fixed-point iterations for the column of each point.

    Returns:
        ``(beams, columns, 4)`` float32: range (m, -1 where no point), intensity (0 when the
        points have none), elongation 0, no-label-zone 0.
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] < 3:
        raise ValueError(f"points must be (N, 3) or (N, 4), got shape {pts.shape}")
    e = calibration.extrinsic
    e_inv = np.linalg.inv(e)
    xyz = pts[:, :3]
    yaw_e = np.arctan2(e[1, 0], e[0, 0])

    def column_of(q_sensor):
        az = np.arctan2(q_sensor[:, 1], q_sensor[:, 0])
        c = columns - 0.5 - columns * (((az + yaw_e) / np.pi) + 1.0) / 2.0
        return np.round(c).astype(np.int64) % columns

    q = xyz @ e_inv[:3, :3].T + e_inv[:3, 3]
    cols = column_of(q)
    if pixel_pose is not None:
        if world_from_vehicle is None:
            raise ValueError("pixel_pose needs world_from_vehicle")
        pose = np.asarray(pixel_pose, dtype=np.float64)
        if pose.shape != (beams, columns, 6):
            raise ValueError(f"pixel_pose must be ({beams}, {columns}, 6), got {pose.shape}")
        col_pose = pose[0]
        rot = euler_to_rotation(col_pose[:, 0], col_pose[:, 1], col_pose[:, 2])
        wfv = np.asarray(world_from_vehicle, dtype=np.float64)
        world = xyz @ wfv[:3, :3].T + wfv[:3, 3]
        for _ in range(max(1, iterations)):
            r = rot[cols]
            local = np.einsum("nji,nj->ni", r, world - col_pose[cols, 3:6])
            q = local @ e_inv[:3, :3].T + e_inv[:3, 3]
            cols = column_of(q)
    rng = np.linalg.norm(q, axis=1)
    inc = np.arcsin(np.clip(q[:, 2] / np.maximum(rng, 1e-12), -1.0, 1.0))
    row_inc = beam_inclinations_rows(calibration, beams)  # descending
    asc = row_inc[::-1]
    k = np.clip(np.searchsorted(asc, inc), 1, beams - 1)
    k = np.where(np.abs(asc[k - 1] - inc) <= np.abs(asc[k] - inc), k - 1, k)
    rows = beams - 1 - k
    out = np.zeros((beams, columns, 4), dtype=np.float32)
    out[..., 0] = -1.0
    order = np.argsort(-rng)  # far first, so nearer points overwrite
    out[rows[order], cols[order], 0] = rng[order]
    if pts.shape[1] > 3:
        out[rows[order], cols[order], 1] = pts[order, 3]
    return out
