"""LiDAR returns and rays of one frame in the vehicle frame.

:class:`RangeImageProjector` converts a range image to vehicle-frame points exactly as
:func:`dpocc.sources.frame.range_image_to_points` does, but with the per-pixel
beam directions computed once per calibration, so a frame costs a few multiply-adds per pixel.
It also returns the azimuth of every pixel without a return: those beams are rays that cross the
whole grid (docs/decisions.md, "Free space").
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from dpocc.sources.frame import (
    Frame,
    LidarCalibration,
    beam_inclinations_rows,
    column_azimuths,
    euler_to_rotation,
)

__all__ = ["FrameRays", "RangeImageProjector", "frame_rays"]

_FAR = 1.0e6
"""Distance (m) of the virtual point put on a beam without a return to find its direction."""


@dataclass
class FrameRays:
    """The rays of one sweep.

    The returns are kept as three coordinate arrays (fast to filter); :attr:`points` stacks them.

    Attributes:
        x, y, z: ``(N,)`` float64 returns, metres, vehicle frame.
        dir_x, dir_y: ``(N,)`` a 2-D vector along each return's ray from the sensor (the
            return's offset from the sensor, metres, or its beam's unit direction without
            per-pixel poses), in the working precision (float32 on the range-image path with
            one pose per column, else float64); :attr:`azimuth` is ``atan2(dir_y, dir_x)``.
        reach: ``(N,)`` float64 2-D distance of each return from the sensor, metres.
        miss_azimuth: ``(M,)`` float64 vehicle-frame azimuth (radians, from the sensor) of the
            beams without a return; empty when the frame has no range image.
        sensor: ``(3,)`` float64 sensor position in the vehicle frame, metres.
    """

    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    dir_x: np.ndarray
    dir_y: np.ndarray
    reach: np.ndarray
    miss_azimuth: np.ndarray
    sensor: np.ndarray

    @cached_property
    def azimuth(self) -> np.ndarray:
        """``(N,)`` float64 azimuth of each return seen from the sensor, radians (vehicle
        frame), computed in the working precision when first asked for."""
        return np.arctan2(self.dir_y, self.dir_x).astype(np.float64)

    @property
    def points(self) -> np.ndarray:
        """``(N, 3)`` float64 returns (x, y, z)."""
        return np.stack([self.x, self.y, self.z], axis=1)

    @classmethod
    def from_points(
        cls, points: np.ndarray, sensor: np.ndarray, miss_azimuth: np.ndarray | None = None
    ) -> FrameRays:
        """Rays from the sensor to each of ``points`` ``(N, >=3)``."""
        pts = np.asarray(points, dtype=np.float64)
        x, y, z = (np.ascontiguousarray(pts[:, k]) for k in range(3))
        dx = x - sensor[0]
        dy = y - sensor[1]
        miss = np.zeros(0) if miss_azimuth is None else miss_azimuth
        reach = np.sqrt(dx * dx + dy * dy)
        return cls(x, y, z, dx, dy, reach, miss, np.asarray(sensor))


class RangeImageProjector:
    """Per-calibration cache of beam directions for range images of one shape.

    Args:
        calibration: the LiDAR calibration.
        beams, columns: range-image shape.
    """

    def __init__(self, calibration: LidarCalibration, beams: int, columns: int) -> None:
        self.beams = int(beams)
        self.columns = int(columns)
        self.extrinsic = calibration.extrinsic.copy()
        self.inclinations = calibration.beam_inclinations.copy()
        inc = beam_inclinations_rows(calibration, self.beams)
        az = column_azimuths(calibration.extrinsic, self.columns)
        cos_inc = np.cos(inc)
        # Separable form of the sensor-frame directions, for poses that vary by column.
        self._cos_inc = cos_inc
        self._sin_inc = np.sin(inc)
        self._cos_az = np.cos(az)
        self._sin_az = np.sin(az)
        d = np.empty((self.beams, self.columns, 3), dtype=np.float64)
        d[..., 0] = cos_inc[:, None] * np.cos(az)[None, :]
        d[..., 1] = cos_inc[:, None] * np.sin(az)[None, :]
        d[..., 2] = np.sin(inc)[:, None]
        rot = self.extrinsic[:3, :3]
        # Unit beam directions in the vehicle frame, (beams, columns, 3).
        self.directions = d @ rot.T
        self.origin = self.extrinsic[:3, 3].copy()
        # Without per-pixel poses a pixel's ray leaves the sensor along its beam, so its
        # azimuth and the horizontal share of its range do not depend on the range.
        flat = self.directions.reshape(-1, 3)
        self._dir_xyz = [np.ascontiguousarray(flat[:, k]) for k in range(3)]
        self._dir_bw = [d.reshape(self.beams, self.columns) for d in self._dir_xyz]
        self._azimuth_flat = np.arctan2(flat[:, 1], flat[:, 0])
        self._horizontal_flat = np.hypot(flat[:, 0], flat[:, 1])

    def matches(self, calibration: LidarCalibration, beams: int, columns: int) -> bool:
        """Whether this cache serves ``calibration`` at shape ``(beams, columns)``."""
        return (
            beams == self.beams
            and columns == self.columns
            and np.array_equal(calibration.extrinsic, self.extrinsic)
            and np.array_equal(calibration.beam_inclinations, self.inclinations)
        )

    def project(
        self,
        range_image: np.ndarray,
        pixel_pose: np.ndarray | None = None,
        world_from_vehicle: np.ndarray | None = None,
    ) -> FrameRays:
        """Returns and miss directions of one range image.

        Args:
            range_image: ``(beams, columns, C)``, channel 0 range in metres (<= 0: no return).
            pixel_pose: optional ``(beams, columns, 6)`` per-pixel vehicle -> world pose (roll,
                pitch, yaw rad; x, y, z m) at firing time; needs ``world_from_vehicle``.
            world_from_vehicle: ``(4, 4)`` frame pose.

        Returns:
            :class:`FrameRays` with the returns in row-major pixel order.
        """
        ri = np.asarray(range_image)
        if ri.ndim != 3 or ri.shape[:2] != (self.beams, self.columns):
            raise ValueError(
                f"range_image must be ({self.beams}, {self.columns}, C), got shape {ri.shape}"
            )
        rng = ri[..., 0].reshape(-1)
        hit = rng > 0
        if pixel_pose is None:
            r = rng[hit].astype(np.float64)
            x, y, z = (r * d[hit] + o for d, o in zip(self._dir_xyz, self.origin, strict=True))
            return FrameRays(
                x=x,
                y=y,
                z=z,
                dir_x=self._dir_xyz[0][hit],
                dir_y=self._dir_xyz[1][hit],
                reach=r * self._horizontal_flat[hit],
                miss_azimuth=self._azimuth_flat[~hit],
                sensor=self.origin.copy(),
            )
        if world_from_vehicle is None:
            raise ValueError("pixel_pose needs world_from_vehicle to return to the vehicle frame")
        pose = np.asarray(pixel_pose)
        if pose.shape != (self.beams, self.columns, 6):
            raise ValueError(
                f"pixel_pose must be ({self.beams}, {self.columns}, 6) to match the range image, "
                f"got {pose.shape}"
            )
        inv = np.linalg.inv(np.asarray(world_from_vehicle, dtype=np.float64))
        if np.all(pose == pose[:1]):
            # One pose per column (one firing time per column, as Waymo and the simulator do).
            # With M_c = inv(frame) R_c E the vehicle-frame direction of pixel (b, c) is
            # cos(inc_b) (M_c[:, 0] cos az_c + M_c[:, 1] sin az_c) + sin(inc_b) M_c[:, 2]: a
            # few outer products instead of a 3 x 3 product per pixel.
            p = pose[0].astype(np.float64)
            rot = inv[:3, :3] @ euler_to_rotation(p[:, 0], p[:, 1], p[:, 2])  # (W, 3, 3)
            m = rot @ self.extrinsic[:3, :3]
            a = m[:, :, 0] * self._cos_az[:, None] + m[:, :, 1] * self._sin_az[:, None]
            b = m[:, :, 2]
            o = np.einsum("wij,j->wi", rot, self.origin) + p[:, 3:6] @ inv[:3, :3].T + inv[:3, 3]
            # float32 for the per-pixel arithmetic: 6e-8 relative, under 1e-5 m at 75 m.
            r_all = np.where(hit, rng, 0.0).astype(np.float32).reshape(self.beams, self.columns)
            ci = self._cos_inc.astype(np.float32)[:, None]
            si = self._sin_inc.astype(np.float32)[:, None]
            a32, b32, o32 = (v.astype(np.float32) for v in (a, b, o))
            dirs = [ci * a32[None, :, k] + si * b32[None, :, k] for k in range(3)]
            moved = [(r_all * dirs[k] + o32[None, :, k]).reshape(-1) for k in range(3)]
            miss = np.arctan2(dirs[1].reshape(-1)[~hit], dirs[0].reshape(-1)[~hit])
            miss = miss.astype(np.float64)
        else:
            # Every pixel has its own pose; pixels without a return get a far virtual point
            # whose direction from the sensor gives the beam's azimuth.
            r_all = np.where(hit, rng, _FAR).reshape(self.beams, self.columns)
            local = [r_all * d + o for d, o in zip(self._dir_bw, self.origin, strict=True)]
            p = pose.astype(np.float64)
            rot = inv[:3, :3] @ euler_to_rotation(p[..., 0], p[..., 1], p[..., 2])
            trans = p[..., 3:6] @ inv[:3, :3].T + inv[:3, 3]
            moved = [
                (
                    rot[..., k, 0] * local[0]
                    + rot[..., k, 1] * local[1]
                    + rot[..., k, 2] * local[2]
                    + trans[..., k]
                ).reshape(-1)
                for k in range(3)
            ]
            far_x, far_y = moved[0][~hit], moved[1][~hit]
            miss = np.arctan2(far_y - self.origin[1], far_x - self.origin[0])
        hx, hy, hz = (v[hit] for v in moved)
        sensor = self.origin
        # Azimuth and 2-D reach in the working precision (float32 on the per-column path).
        dx = hx - hx.dtype.type(sensor[0])
        dy = hy - hy.dtype.type(sensor[1])
        return FrameRays(
            x=hx.astype(np.float64),
            y=hy.astype(np.float64),
            z=hz.astype(np.float64),
            dir_x=dx,
            dir_y=dy,
            reach=np.sqrt(dx * dx + dy * dy).astype(np.float64),
            miss_azimuth=miss,
            sensor=sensor.copy(),
        )


def frame_rays(frame: Frame, projector: RangeImageProjector | None = None) -> FrameRays:
    """The rays of ``frame``: its returns and, with a range image, the beams without one.

    Args:
        frame: the sweep. When ``frame.points`` is set it is used as is (no miss rays).
        projector: a cache for the frame's calibration and range-image shape, or None to build
            one.
    """
    sensor = frame.calibration.sensor_position
    if frame.points is not None:
        pts = np.asarray(frame.points)
        if pts.ndim != 2 or pts.shape[1] < 3:
            raise ValueError(f"Frame.points must be (N, >=3), got shape {pts.shape}")
        return FrameRays.from_points(pts, sensor)
    beams, columns = frame.range_image.shape[:2]
    if projector is None or not projector.matches(frame.calibration, beams, columns):
        projector = RangeImageProjector(frame.calibration, beams, columns)
    return projector.project(frame.range_image, frame.range_image_pose, frame.world_from_vehicle)
