"""Measurement grids from LiDAR rays (docs/decisions.md, "Free space", "Measurement masses").

A cell is **occupied** when a non-ground point (below the height limit) falls in it, **free**
when a ray from the sensor crosses it before the ray's first occupied cell and before the ray's
end (its return, or the grid border for a beam without a return), and **unknown** otherwise.

Polar formulation
-----------------
Rays are grouped into ``n_bins`` equal azimuth bins around the sensor; bin ``b`` is centred on
``-pi + (b + 0.5) * 2 pi / n_bins``. With ``n_bins`` equal to the range image's column count,
these centres are exactly the vehicle-frame azimuths of the columns of a Waymo-style range image
(docs/decisions.md, "Range image geometry"), so each bin is one column of beams. For each bin
the cells its centre ray crosses are found once per grid by exact traversal (every crossing of a
grid line, in order, with the distance ``r_in`` at which the ray enters each cell). Per frame:

- ``reach[b]`` = the farthest 2-D return distance of the bin's rays (``inf`` for a beam without
  a return);
- ``block[b]`` = ``r_in`` of the first occupied cell along the bin's ray;
- a cell along the ray is free when ``r_in < min(reach[b], block[b])``.

This is the exact traversal of the bin's centre ray, stopped where the farthest of its beams
stops; a beam's own azimuth differs from its bin centre by at most half a bin. Everything is
vectorized over rays, bins and cells.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from dpocc.eogm.config import MeasurementConfig
from dpocc.eogm.grid import GridSpec

__all__ = ["MeasurementConfig", "RayCaster", "measurement_masses"]

_EDGE_PER_BIN = 1.5e-6
"""Distance to a bin edge, in bins per bin of the circle, within which
:meth:`RayCaster.bin_of_direction` asks numpy's azimuth (4e-3 bins at 2650 bins: four times
its float32 estimate's error bound, which grows with the bin count)."""


class RayCaster:
    """Free space along rays from a fixed sensor position (see the module docstring).

    Args:
        grid: the measurement grid.
        sensor_xy: ``(2,)`` sensor position (metres, vehicle frame); must lie inside the grid.
        n_bins: number of azimuth bins.
    """

    def __init__(self, grid: GridSpec, sensor_xy: np.ndarray, n_bins: int) -> None:
        self.grid = grid
        self.n_bins = int(n_bins)
        sx, sy = (float(v) for v in np.asarray(sensor_xy, dtype=np.float64)[:2])
        if not grid.contains(sx, sy):
            raise ValueError(
                f"the sensor at ({sx:.3f}, {sy:.3f}) m lies outside the grid "
                f"x [{grid.x_min:.3f}, {grid.x_max:.3f}), y [{grid.y_min:.3f}, {grid.y_max:.3f})"
            )
        self.sensor_xy = np.array([sx, sy])
        self._traverse()

    @property
    def bin_width(self) -> float:
        return 2.0 * math.pi / self.n_bins

    def bin_centers(self) -> np.ndarray:
        """``(n_bins,)`` azimuth of each bin's centre ray, radians."""
        return -math.pi + (np.arange(self.n_bins) + 0.5) * self.bin_width

    def bin_of(self, azimuth: np.ndarray) -> np.ndarray:
        """``(N,)`` int64 bin of each azimuth (radians, any range)."""
        a = np.asarray(azimuth, dtype=np.float64)
        b = np.floor((a + math.pi) / self.bin_width).astype(np.int64)
        if b.size and (b.min() < 0 or b.max() >= self.n_bins):
            b = np.mod(b, self.n_bins)
        return b

    def bin_of_direction(self, dir_x: np.ndarray, dir_y: np.ndarray) -> np.ndarray:
        """``(N,)`` int64 bin of the azimuth ``atan2(dir_y, dir_x)``: bit for bit
        ``bin_of(np.arctan2(dir_y, dir_x))`` in the arrays' precision (float32 or float64).

        numpy's ``arctan2`` calls the C library once per element (about 28 ns); torch's is
        vectorised, and each is within 1-2 ulp of the true azimuth. The bins come from
        torch's azimuths in float32, ``floor((az + pi) * n_bins / (2 pi))``, which lies within
        about 1e-3 bins of ``(a + pi) / bin_width`` for numpy's azimuth ``a`` at 2650 bins (4
        ulp between the two azimuths, 4e-4 bins; the float32 constants and roundings, 4e-4;
        both in proportion to the bin count); where it lies within
        ``_EDGE_PER_BIN * n_bins`` bins of an integer, numpy's azimuth and formula decide.
        """
        dir_x, dir_y = np.asarray(dir_x), np.asarray(dir_y)
        with torch.no_grad():
            az = torch.atan2(torch.from_numpy(dir_y), torch.from_numpy(dir_x)).float()
            v = (az + math.pi) * (self.n_bins / (2.0 * math.pi))
            b = torch.floor(v)
            frac = v - b
            margin = _EDGE_PER_BIN * self.n_bins
            edge = torch.nonzero((frac < margin) | (frac > 1.0 - margin)).ravel().numpy()
            b = b.to(torch.int64).numpy()
        if len(edge):
            exact = np.arctan2(dir_y[edge], dir_x[edge]).astype(np.float64)
            b[edge] = np.floor((exact + math.pi) / self.bin_width).astype(np.int64)
        if b.size and (b.min() < 0 or b.max() >= self.n_bins):
            b = np.mod(b, self.n_bins)
        return b

    def _traverse(self) -> None:
        """Exact traversal of every bin's centre ray, from the sensor to the grid border."""
        g = self.grid
        sx, sy = self.sensor_xy
        theta = self.bin_centers()
        dx, dy = np.cos(theta), np.sin(theta)
        xs = g.x_min + np.arange(g.width + 1) * g.resolution
        ys = g.y_min + np.arange(g.height + 1) * g.resolution
        with np.errstate(divide="ignore", invalid="ignore"):
            tx = (xs[None, :] - sx) / dx[:, None]
            ty = (ys[None, :] - sy) / dy[:, None]
            # Distance to the border: the nearest exit through x or y.
            exit_x = np.where(dx > 0, (g.x_max - sx) / dx, (g.x_min - sx) / dx)
            exit_y = np.where(dy > 0, (g.y_max - sy) / dy, (g.y_min - sy) / dy)
        exit_x = np.where(np.abs(dx) < 1e-15, np.inf, exit_x)
        exit_y = np.where(np.abs(dy) < 1e-15, np.inf, exit_y)
        t_exit = np.minimum(exit_x, exit_y)
        t = np.concatenate([np.zeros((self.n_bins, 1)), tx, ty, t_exit[:, None]], axis=1)
        t = np.where(np.isfinite(t) & (t >= 0) & (t <= t_exit[:, None]), t, np.inf)
        t.sort(axis=1)
        t0, t1 = t[:, :-1], t[:, 1:]
        with np.errstate(invalid="ignore"):
            valid = np.isfinite(t1) & (t1 - t0 > 1e-9)
        b_idx, k_idx = np.nonzero(valid)
        r_in = t0[b_idx, k_idx]
        r_out = t1[b_idx, k_idx]
        mid = 0.5 * (r_in + r_out)
        row, col, inside = g.cell_of(sx + mid * dx[b_idx], sy + mid * dy[b_idx])
        keep = inside
        self.entry_bin = b_idx[keep]
        self.entry_cell = (row * g.width + col)[keep]
        self.entry_r_in = r_in[keep]
        counts = np.bincount(self.entry_bin, minlength=self.n_bins)
        if np.any(counts == 0):
            raise RuntimeError("ray traversal left an azimuth bin without cells")
        self.bin_start = np.concatenate([[0], np.cumsum(counts)[:-1]])

    def free_cells(
        self, occupied: np.ndarray, ray_azimuth: np.ndarray, ray_reach: np.ndarray
    ) -> np.ndarray:
        """Cells crossed by a ray before its first occupied cell and before its end.

        Args:
            occupied: ``(H, W)`` bool occupied cells.
            ray_azimuth: ``(N,)`` azimuth of each ray from the sensor, radians (vehicle frame).
            ray_reach: ``(N,)`` 2-D length of each ray from the sensor, metres (``inf``: to the
                border).

        Returns:
            ``(H, W)`` bool free cells (occupied cells are never free).
        """
        return self.free_cells_of_bins(occupied, self.bin_of(ray_azimuth), ray_reach)

    def free_cells_of_bins(
        self, occupied: np.ndarray, ray_bin: np.ndarray, ray_reach: np.ndarray
    ) -> np.ndarray:
        """:meth:`free_cells` of rays given by their bins (``(N,)`` int64, :meth:`bin_of`)."""
        g = self.grid
        occ = np.asarray(occupied, dtype=bool).ravel()
        if occ.size != g.height * g.width:
            raise ValueError(f"occupied must be {g.shape}, got shape {np.shape(occupied)}")
        bins = torch.from_numpy(np.ascontiguousarray(ray_bin, dtype=np.int64))
        reach_t = torch.from_numpy(np.ascontiguousarray(ray_reach, dtype=np.float64))
        reach = torch.zeros(self.n_bins, dtype=torch.float64)
        reach.scatter_reduce_(0, bins, reach_t, "amax")
        r_occ = np.where(occ[self.entry_cell], self.entry_r_in, np.inf)
        block = np.minimum.reduceat(r_occ, self.bin_start)
        limit = np.minimum(reach.numpy(), block)
        free_e = self.entry_r_in < limit[self.entry_bin]
        free = np.zeros(occ.size, dtype=bool)
        free[self.entry_cell[free_e]] = True
        free &= ~occ
        return free.reshape(g.shape)


def measurement_masses(
    occupied: np.ndarray,
    free: np.ndarray,
    config: MeasurementConfig,
    ego: np.ndarray | None = None,
) -> np.ndarray:
    """Measurement masses of a grid.

    Args:
        occupied, free: ``(H, W)`` bool cells (occupied wins where both are set).
        config: the masses.
        ego: optional ``(H, W)`` bool ego footprint, set to ``m(O) = ego_mass`` over everything.

    Returns:
        ``(2, H, W)`` float32 masses (channel 0 m(O), channel 1 m(F)); unknown cells are
        vacuous ``(0, 0)``.
    """
    occupied = np.asarray(occupied, dtype=bool)
    free = np.asarray(free, dtype=bool) & ~occupied
    m = np.zeros((2, *occupied.shape), dtype=np.float32)
    m[0][occupied] = config.occupied_mass
    m[1][free] = config.free_mass
    if ego is not None:
        m[0][ego] = config.ego_mass
        m[1][ego] = 0.0
    return m
