"""Temporal fusion of measurement grids (docs/decisions.md, "Temporal fusion").

The posterior of frame ``t - 1`` is resampled into the grid of frame ``t`` (backward warp: every
current cell looks up where its centre was in the previous grid, so no cell inside the overlap is
left without a source, whatever the rotation), discounted by ``alpha`` (information aging) and
combined with the current measurement by Dempster's rule. Cells whose source lies outside the
previous grid enter vacuous. The filter runs continuously over a whole segment.
"""

from __future__ import annotations

import numpy as np

from dpocc import evidential
from dpocc.eogm.config import INTERPOLATIONS
from dpocc.eogm.grid import GridSpec

__all__ = ["INTERPOLATIONS", "TemporalFilter", "relative_pose_2d", "warp_masses"]

_SNAP = 1e-6
"""Sample coordinates within this many cells of an integer are snapped to it, so whole-cell
motions copy cells exactly despite floating-point noise in the poses."""


def relative_pose_2d(prev_pose: np.ndarray, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The map from current-frame to previous-frame coordinates, in the ground plane.

    ``p_prev = R @ p_cur + t`` with ``R, t`` taken from ``inv(prev_pose) @ pose`` (both
    ``(4, 4)`` world_from_vehicle).

    Returns:
        ``(R, t)``: ``(2, 2)`` and ``(2,)`` float64.
    """
    rel = np.linalg.inv(np.asarray(prev_pose, dtype=np.float64)) @ np.asarray(pose, np.float64)
    return rel[:2, :2].copy(), rel[:2, 3].copy()


def warp_masses(
    masses: np.ndarray,
    prev_pose: np.ndarray,
    pose: np.ndarray,
    grid: GridSpec,
    interpolation: str = "bilinear",
) -> np.ndarray:
    """Resample masses of the previous frame's grid into the current frame's grid.

    Args:
        masses: ``(..., 2, H, W)`` masses in the grid of the frame with ``prev_pose``.
        prev_pose, pose: ``(4, 4)`` world_from_vehicle of the previous and the current frame.
        grid: the grid (same for both frames).
        interpolation: ``"bilinear"`` (default; a convex combination of valid masses is a valid
            mass, and sub-cell motion is carried over) or ``"nearest"``.

    Returns:
        ``(..., 2, H, W)`` masses, same dtype; cells outside the previous grid are vacuous
        (bilinear samples near its border mix in vacuous mass for the outside neighbours).
    """
    if interpolation not in INTERPOLATIONS:
        raise ValueError(
            f"eogm.fusion.interpolation must be one of {INTERPOLATIONS}, got {interpolation!r}"
        )
    m = np.asarray(masses)
    h, w = grid.shape
    if m.shape[-3:] != (2, h, w):
        raise ValueError(f"masses must be (..., 2, {h}, {w}), got shape {m.shape}")
    rot, trans = relative_pose_2d(prev_pose, pose)
    xc = grid.x_centers()
    yc = grid.y_centers()
    px = rot[0, 0] * xc[None, :] + rot[0, 1] * yc[:, None] + trans[0]
    py = rot[1, 0] * xc[None, :] + rot[1, 1] * yc[:, None] + trans[1]
    u = (px - xc[0]) / grid.resolution  # continuous column in the previous grid
    v = (py - yc[0]) / grid.resolution  # continuous row
    for a in (u, v):
        r = np.round(a)
        snap = np.abs(a - r) < _SNAP
        a[snap] = r[snap]
    lead = m.shape[:-3]
    # A one-cell vacuous border: clipped indices of samples outside the grid land on it.
    pad = np.zeros((*lead, 2, h + 2, w + 2), dtype=np.float64)
    pad[..., 1:-1, 1:-1] = m
    flat = pad.reshape(-1, (h + 2) * (w + 2))
    if interpolation == "nearest":
        ui = np.clip(np.round(u).astype(np.int64) + 1, 0, w + 1)
        vi = np.clip(np.round(v).astype(np.int64) + 1, 0, h + 1)
        out = np.take(flat, (vi * (w + 2) + ui).ravel(), axis=1)
        return out.reshape(m.shape).astype(m.dtype, copy=False)
    u0 = np.floor(u)
    v0 = np.floor(v)
    fu = (u - u0).ravel()
    fv = (v - v0).ravel()
    iu = u0.astype(np.int64).ravel() + 1
    iv = v0.astype(np.int64).ravel() + 1
    c0 = np.clip(iu, 0, w + 1)
    c1 = np.clip(iu + 1, 0, w + 1)
    r0 = np.clip(iv, 0, h + 1) * (w + 2)
    r1 = np.clip(iv + 1, 0, h + 1) * (w + 2)

    def take(index: np.ndarray) -> np.ndarray:
        return np.take(flat, index, axis=1)  # much faster than flat[:, index]

    top = take(r0 + c0) * (1.0 - fu) + take(r0 + c1) * fu
    bottom = take(r1 + c0) * (1.0 - fu) + take(r1 + c1) * fu
    out = top * (1.0 - fv) + bottom * fv
    return out.reshape(m.shape).astype(m.dtype, copy=False)


class TemporalFilter:
    """Evidential occupancy filter over one segment.

    Args:
        grid: the grid.
        alpha: discount of the previous posterior (0.9 [code]; see "Information aging" in
            docs/decisions.md).
        interpolation: resampling of the previous posterior, see :func:`warp_masses`.
    """

    def __init__(self, grid: GridSpec, alpha: float = 0.9, interpolation: str = "bilinear"):
        if not isinstance(alpha, int | float) or not 0.0 <= alpha <= 1.0:
            raise ValueError(f"eogm.fusion.alpha must lie in [0, 1], got {alpha!r}")
        if interpolation not in INTERPOLATIONS:
            raise ValueError(
                f"eogm.fusion.interpolation must be one of {INTERPOLATIONS}, got {interpolation!r}"
            )
        self.grid = grid
        self.alpha = float(alpha)
        self.interpolation = interpolation
        self.state: np.ndarray | None = None
        self.pose: np.ndarray | None = None

    def reset(self) -> None:
        """Forget the posterior (start of a new segment)."""
        self.state = None
        self.pose = None

    def prior(self, pose: np.ndarray) -> np.ndarray:
        """The previous posterior warped into the frame with ``pose`` and discounted.

        Returns:
            ``(2, H, W)`` float64 (vacuous before the first update).
        """
        if self.state is None:
            return np.zeros((2, *self.grid.shape), dtype=np.float64)
        warped = warp_masses(self.state, self.pose, pose, self.grid, self.interpolation)
        return evidential.discount(warped, self.alpha)

    def update(self, measurement: np.ndarray, pose: np.ndarray) -> np.ndarray:
        """Fuse one measurement grid.

        Args:
            measurement: ``(2, H, W)`` measurement masses of the frame.
            pose: ``(4, 4)`` world_from_vehicle of the frame.

        Returns:
            ``(2, H, W)`` float64 posterior masses (also kept as the filter state).
        """
        meas = np.asarray(measurement, dtype=np.float64)
        if meas.shape != (2, *self.grid.shape):
            raise ValueError(
                f"measurement must be (2, {self.grid.height}, {self.grid.width}), "
                f"got shape {meas.shape}"
            )
        pose = np.asarray(pose, dtype=np.float64).reshape(4, 4)
        post = evidential.combine(self.prior(pose), meas)
        self.state = post
        self.pose = pose.copy()
        return post
