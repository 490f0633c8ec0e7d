"""Grid geometry of the egocentric eOGM (docs/decisions.md, "Coordinates and grid").

The grid is fixed to the vehicle frame (x forward, y left, metres) with the vehicle origin at its
centre. Arrays are indexed ``[row, col]`` with the row along y and the column along x; the centre
of cell index ``i`` (row or column) lies at ``(i - (n - 1) / 2) * resolution``, which for the
paper's 128 cells at 1/3 m is ``-21.1667 + i / 3`` m.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

__all__ = ["EGO_FOOTPRINT", "GridSpec", "ego_footprint_mask"]

EGO_FOOTPRINT: tuple[float, float, float, float] = (-0.8, 4.371, -1.0, 1.0)
"""Ego vehicle footprint ``(x_min, x_max, y_min, y_max)`` in metres, vehicle frame.

The released code's rectangle (docs/decisions.md, "Ego footprint").
"""


@dataclass(frozen=True)
class GridSpec:
    """Size and resolution of an egocentric grid centred on the vehicle origin.

    Attributes:
        height: number of rows (cells along y).
        width: number of columns (cells along x).
        resolution: cell edge length, metres.

    No defaults: the grids are the ``grid`` config group (``dpocc/conf/grid/*.yaml``; the
    paper's is ``paper.yaml``), read with :meth:`from_config`.
    """

    height: int
    width: int
    resolution: float

    def __post_init__(self) -> None:
        for name in ("height", "width"):
            value = getattr(self, name)
            if not isinstance(value, int | np.integer) or isinstance(value, bool) or value < 2:
                raise ValueError(f"grid.{name} must be an integer >= 2, got {value!r}")
            object.__setattr__(self, name, int(value))
        res = self.resolution
        if not isinstance(res, int | float) or isinstance(res, bool) or not res > 0:
            raise ValueError(f"grid.resolution must be a positive number of metres, got {res!r}")
        if not math.isfinite(float(res)):
            raise ValueError(f"grid.resolution must be finite, got {res!r}")
        object.__setattr__(self, "resolution", float(res))

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any] | None) -> GridSpec:
        """Build from a mapping with the keys ``height``, ``width`` and ``resolution``.

        Raises:
            ValueError: on an unknown or missing key or a bad value, naming the key.
        """
        cfg = dict(cfg or {})
        keys = {"height", "width", "resolution"}
        unknown, missing = sorted(set(cfg) - keys), sorted(keys - set(cfg))
        if unknown:
            raise ValueError(f"grid: unknown key(s) {unknown}; expected height, width, resolution")
        if missing:
            raise ValueError(f"grid: missing key(s) {missing}; expected height, width, resolution")
        return cls(**cfg)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @property
    def shape(self) -> tuple[int, int]:
        """``(height, width)`` in cells."""
        return (self.height, self.width)

    @property
    def x_min(self) -> float:
        """Lower x edge of column 0, metres."""
        return -0.5 * self.width * self.resolution

    @property
    def y_min(self) -> float:
        """Lower y edge of row 0, metres."""
        return -0.5 * self.height * self.resolution

    @property
    def x_max(self) -> float:
        return 0.5 * self.width * self.resolution

    @property
    def y_max(self) -> float:
        return 0.5 * self.height * self.resolution

    def x_centers(self) -> np.ndarray:
        """``(width,)`` float64 x of each column centre, metres."""
        return (np.arange(self.width) - (self.width - 1) / 2.0) * self.resolution

    def y_centers(self) -> np.ndarray:
        """``(height,)`` float64 y of each row centre, metres."""
        return (np.arange(self.height) - (self.height - 1) / 2.0) * self.resolution

    def cell_of(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cell of each point.

        Args:
            x, y: ``(N,)`` coordinates in metres, vehicle frame.

        Returns:
            ``(row, col, inside)``: ``(N,)`` int64 indices and a bool mask of the points that fall
            inside the grid (indices of outside points are clipped and must not be used).
        """
        u = (np.asarray(x, dtype=np.float64) - self.x_min) / self.resolution
        v = (np.asarray(y, dtype=np.float64) - self.y_min) / self.resolution
        inside = (u >= 0) & (u < self.width) & (v >= 0) & (v < self.height)
        # Truncation equals floor on the clipped, non-negative values.
        col = np.clip(u, 0, self.width - 1).astype(np.int64)
        row = np.clip(v, 0, self.height - 1).astype(np.int64)
        return row, col, inside

    def contains(self, x: float, y: float) -> bool:
        """Whether the point ``(x, y)`` (metres) lies inside the grid."""
        return self.x_min <= x < self.x_max and self.y_min <= y < self.y_max


def ego_footprint_mask(
    grid: GridSpec, footprint: tuple[float, float, float, float] = EGO_FOOTPRINT
) -> np.ndarray:
    """Cells covered by the ego vehicle: those whose centre lies inside ``footprint``.

    Args:
        grid: the grid.
        footprint: ``(x_min, x_max, y_min, y_max)`` metres, vehicle frame.

    Returns:
        ``(H, W)`` bool.
    """
    x0, x1, y0, y1 = (float(v) for v in footprint)
    if not (x0 < x1 and y0 < y1):
        raise ValueError(f"ego_footprint must be (x_min, x_max, y_min, y_max), got {footprint}")
    xs = grid.x_centers()
    ys = grid.y_centers()
    in_x = (xs >= x0) & (xs <= x1)
    in_y = (ys >= y0) & (ys <= y1)
    return in_y[:, None] & in_x[None, :]
