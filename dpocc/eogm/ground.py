"""Ground segmentation by ring-wise region growing (docs/decisions.md, "Ground segmentation").

Points are binned into a square grid (cell 1/3 m) centred on the vehicle origin. Starting from the
cell under the sensor, whose reference ground height is ``seed_z`` (the vehicle origin lies on the
ground, so the ground under the TOP LiDAR mounted 2.184 m up is at z = 0), the growth
proceeds outward ring by ring, a ring being the cells at one Chebyshev distance from the sensor
cell. For a cell of ring ``k``:

- its reference height is the mean ground height of its 8-neighbours in ring ``k - 1`` (one to
  three cells; the sensor cell uses ``seed_z``);
- it is **ground** when it has points, they are flat (``max z - min z < s``) and their max z is
  within ``s`` of the reference (``|max z - ref| < s``; ``max_step`` can set this second
  threshold apart); its ground height is then its max z;
- otherwise (an obstacle, or no points) it passes the reference height on unchanged, so the
  growth continues behind obstacles and through empty cells.

A point is ground when its cell is ground. ``s = 0.12 m`` [code]. Each ring is processed with
vectorized numpy; only the rings are looped over. (The paper segments the ground with a Markov
random field after Postica et al. 2016; the region growing is the released code's, with two of
its errors corrected.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from dpocc.eogm.config import GroundConfig
from dpocc.eogm.grid import GridSpec

__all__ = ["GroundConfig", "GroundResult", "GroundSegmenter"]


@dataclass
class GroundResult:
    """Output of :meth:`GroundSegmenter.segment`.

    Attributes:
        is_ground: ``(N,)`` bool per point (False for points outside the ground grid).
        cell_ground: ``(Hg, Wg)`` bool ground cells.
        height: ``(Hg, Wg)`` float64 ground height estimate per cell, metres.
        grid: the ground grid.
    """

    is_ground: np.ndarray
    cell_ground: np.ndarray
    height: np.ndarray
    grid: GridSpec


class GroundSegmenter:
    """Region-growing ground segmentation over a grid covering ``extent``.

    Args:
        extent: the grid whose area must be covered (normally the eOGM grid).
        sensor_xy: ``(2,)`` sensor position in the vehicle frame, metres; must lie in the grid.
        config: the thresholds.
    """

    def __init__(
        self, extent: GridSpec, sensor_xy: np.ndarray, config: GroundConfig | None = None
    ) -> None:
        self.config = config or GroundConfig()
        cell = float(self.config.cell)
        if abs(cell - extent.resolution) < 1e-12:
            self.grid = extent
        else:
            self.grid = GridSpec(
                height=max(2, math.ceil(extent.height * extent.resolution / cell)),
                width=max(2, math.ceil(extent.width * extent.resolution / cell)),
                resolution=cell,
            )
        sx, sy = (float(v) for v in np.asarray(sensor_xy, dtype=np.float64)[:2])
        if not self.grid.contains(sx, sy):
            raise ValueError(
                f"the sensor at ({sx:.3f}, {sy:.3f}) m lies outside the ground grid "
                f"x [{self.grid.x_min:.3f}, {self.grid.x_max:.3f}), "
                f"y [{self.grid.y_min:.3f}, {self.grid.y_max:.3f})"
            )
        srow, scol, _ = self.grid.cell_of(np.array([sx]), np.array([sy]))
        self.sensor_cell = (int(srow[0]), int(scol[0]))
        self._build_rings()

    def _build_rings(self) -> None:
        h, w = self.grid.shape
        sr, sc = self.sensor_cell
        rows, cols = np.mgrid[0:h, 0:w]
        ring = np.maximum(np.abs(rows - sr), np.abs(cols - sc))
        self.ring = ring
        flat = np.arange(h * w).reshape(h, w)
        nb_idx = np.zeros((h, w, 8), dtype=np.int64)
        nb_ok = np.zeros((h, w, 8), dtype=bool)
        k = 0
        for dr in (-1, 0, 1):
            for dc in (-1, 0, 1):
                if dr == 0 and dc == 0:
                    continue
                r2, c2 = rows + dr, cols + dc
                inside = (r2 >= 0) & (r2 < h) & (c2 >= 0) & (c2 < w)
                r2c, c2c = np.clip(r2, 0, h - 1), np.clip(c2, 0, w - 1)
                nb_idx[..., k] = flat[r2c, c2c]
                nb_ok[..., k] = inside & (ring[r2c, c2c] == ring - 1)
                k += 1
        count = nb_ok.sum(-1)
        weights = np.where(nb_ok, 1.0 / np.maximum(count, 1)[..., None], 0.0)
        order = np.argsort(ring.ravel(), kind="stable")
        ring_sorted = ring.ravel()[order]
        bounds = np.searchsorted(ring_sorted, np.arange(ring.max() + 2))
        pos_of_cell = np.empty(h * w, dtype=np.int64)
        pos_of_cell[order] = np.arange(h * w)
        self._order = order
        self._bounds = bounds
        # Neighbours as positions in ring order; invalid ones carry weight 0.
        self._nb_pos = pos_of_cell[nb_idx.reshape(-1, 8)[order]]
        self._w = weights.reshape(-1, 8)[order]

    def segment(self, xyz: np.ndarray) -> GroundResult:
        """Label the points.

        Args:
            xyz: ``(N, 3)`` points (metres, vehicle frame), already height-filtered.

        Returns:
            A :class:`GroundResult`.
        """
        xyz = np.asarray(xyz, dtype=np.float64)
        row, col, inside = self.grid.cell_of(xyz[:, 0], xyz[:, 1])
        return self.segment_cells(xyz[:, 2], row * self.grid.width + col, inside)

    def segment_cells(self, z: np.ndarray, cell: np.ndarray, inside: np.ndarray) -> GroundResult:
        """Label points given their heights and cells in :attr:`grid`.

        Args:
            z: ``(N,)`` heights, metres.
            cell: ``(N,)`` int64 flat cell index ``row * width + col`` (any value where
                ``inside`` is False).
            inside: ``(N,)`` bool, the point lies in the grid.
        """
        g = self.grid
        n_cells = g.height * g.width
        z = np.asarray(z, dtype=np.float64)
        cell_in = cell[inside]
        z_in = z[inside]
        count = np.bincount(cell_in, minlength=n_cells)
        ci = torch.from_numpy(cell_in)
        zt = torch.from_numpy(np.ascontiguousarray(z_in))
        zmax = torch.full((n_cells,), -np.inf, dtype=torch.float64)
        zmax.scatter_reduce_(0, ci, zt, "amax")
        zmin = torch.full((n_cells,), np.inf, dtype=torch.float64)
        zmin.scatter_reduce_(0, ci, zt, "amin")
        # Work in ring order: position p holds cell self._order[p].
        o = self._order
        zmax_o = zmax.numpy()[o]
        has_o = count[o] > 0
        flat_o = (zmax_o - zmin.numpy()[o]) < self.config.flatness
        candidate = has_o & flat_o
        nb_pos = self._nb_pos
        height_o = np.zeros(n_cells, dtype=np.float64)
        ground_o = np.zeros(n_cells, dtype=bool)
        s = self.config.step
        b = self._bounds
        for k in range(len(b) - 1):
            lo, hi = b[k], b[k + 1]
            if lo == hi:
                continue
            if k == 0:
                ref = np.full(hi - lo, float(self.config.seed_z))
            else:
                ref = (height_o[nb_pos[lo:hi]] * self._w[lo:hi]).sum(axis=1)
            zm = zmax_o[lo:hi]
            ok = candidate[lo:hi] & (np.abs(zm - ref) < s)
            ground_o[lo:hi] = ok
            height_o[lo:hi] = np.where(ok, zm, ref)
        cell_ground = np.empty(n_cells, dtype=bool)
        cell_ground[o] = ground_o
        height = np.empty(n_cells, dtype=np.float64)
        height[o] = height_o
        is_ground = np.zeros(len(z), dtype=bool)
        is_ground[inside] = cell_ground[cell_in]
        return GroundResult(
            is_ground=is_ground,
            cell_ground=cell_ground.reshape(g.shape),
            height=height.reshape(g.shape),
            grid=g,
        )
