"""The constant-velocity baseline: each moving object carried along at its own velocity.

The static part of the scene is predicted as ego persistence; each moving object (an
8-connected component of the last input frame's dynamic mask) is translated at the velocity its
centroid had over the input frames, in the ego-motion-compensated frame
(:func:`constant_velocity`, :func:`object_tracks`). Registered in :data:`dpocc.baselines.BASELINES`
as ``constant_velocity``; docs/baselines.md gives the estimator and its failure cases.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from dpocc.ego_motion import check_baseline_inputs, extrapolate_poses, planar_pose
from dpocc.eogm.fusion import warp_masses
from dpocc.eogm.grid import GridSpec, ego_footprint_mask

__all__ = [
    "MATCH_GATE",
    "VACATED",
    "ObjectTrack",
    "constant_velocity",
    "label_components",
    "object_tracks",
]

VACATED = (0.0, 0.0)
"""``(m(O), m(F))`` given by :func:`constant_velocity` to the cells a moving object covers in
the last input frame before it is moved: vacuous, since the object hid what lies under it
(docs/decisions.md, "Constant-velocity baseline")."""


MATCH_GATE = 2.0
"""Metres: a component of an earlier input frame continues a track only if its centroid lies
within this distance of where the track's constant velocity puts it in that frame (docs/
decisions.md, "Constant-velocity baseline"). 2 m is 20 m/s of unexplained motion per 0.1 s
frame, above the simulator's and urban traffic's speeds, and below the gap between most
neighbouring objects."""

_NEIGHBOURS_8 = tuple((dr, dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1) if dr or dc)


def label_components(mask: np.ndarray) -> tuple[np.ndarray, int]:
    """8-neighbour connected components of a binary grid (a breadth-first search over its set
    cells; no SciPy).

    Args:
        mask: ``(H, W)`` array, a cell is set when nonzero.

    Returns:
        ``(labels, n)``: ``(H, W)`` int32 labels, 0 for unset cells and ``1 .. n`` for the
        components, numbered in raster order (row-major) of their first cell.
    """
    mask = np.asarray(mask) != 0
    if mask.ndim != 2:
        raise ValueError(f"mask must be (H, W), got shape {mask.shape}")
    h, w = mask.shape
    labels = np.zeros((h, w), dtype=np.int32)
    n = 0
    for r0, c0 in zip(*np.nonzero(mask), strict=True):
        if labels[r0, c0]:
            continue
        n += 1
        labels[r0, c0] = n
        queue = deque([(int(r0), int(c0))])
        while queue:
            r, c = queue.popleft()
            for dr, dc in _NEIGHBOURS_8:
                rr, cc = r + dr, c + dc
                if 0 <= rr < h and 0 <= cc < w and mask[rr, cc] and not labels[rr, cc]:
                    labels[rr, cc] = n
                    queue.append((rr, cc))
    return labels, n


@dataclass(frozen=True)
class ObjectTrack:
    """A moving object of the last input frame and its estimated motion.

    Attributes:
        cells: ``(H, W)`` bool, the object's cells (one 8-connected component of the last input
            frame's dynamic mask, ego footprint excluded).
        centroid: ``(2,)`` float64 ``(x, y)`` metres, its ``m(O)``-weighted centroid in the last
            input frame's vehicle frame.
        velocity: ``(2,)`` float64 ``(vx, vy)`` metres per frame, in the same axes, over the
            ground (the ego's own motion removed); zero when no earlier frame was matched.
        frames: number of input frames the track was followed through (1 = unmatched).
    """

    cells: np.ndarray
    centroid: np.ndarray
    velocity: np.ndarray
    frames: int


def _centroids(
    occupied: np.ndarray, mask: np.ndarray, grid: GridSpec, exclude: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray, int]:
    """Labels and ``m(O)``-weighted centroids ``(n, 2)`` (x, y metres, the frame's own vehicle
    frame) of the components of one frame's dynamic mask; a component without ``m(O)`` gets its
    cells' mean."""
    m = np.asarray(mask) != 0
    if exclude is not None:
        m = m & ~exclude
    labels, n = label_components(m)
    xc, yc = grid.x_centers(), grid.y_centers()
    out = np.zeros((n, 2))
    if n:
        idx = labels.ravel() - 1
        sel = idx >= 0
        weight = np.clip(np.asarray(occupied, dtype=np.float64).ravel()[sel], 0.0, None)
        count = np.bincount(idx[sel], minlength=n).astype(np.float64)
        total = np.bincount(idx[sel], weights=weight, minlength=n)
        xs = np.broadcast_to(xc[None, :], labels.shape).ravel()[sel]
        ys = np.broadcast_to(yc[:, None], labels.shape).ravel()[sel]
        for j, coord in enumerate((xs, ys)):
            weighted = np.bincount(idx[sel], weights=weight * coord, minlength=n)
            plain = np.bincount(idx[sel], weights=coord, minlength=n)
            out[:, j] = np.where(total > 0, weighted / np.where(total > 0, total, 1), plain / count)
    return labels, out, n


def object_tracks(
    masses: np.ndarray,
    mask: np.ndarray,
    poses: np.ndarray,
    grid: GridSpec,
    *,
    ego_footprint: tuple[float, float, float, float] | None = None,
    gate: float = MATCH_GATE,
) -> list[ObjectTrack]:
    """The moving objects of the last input frame and their velocities over the ground.

    Each 8-connected component of the last frame's dynamic mask is an object. Its centroid
    (weighted by ``m(O)``) is followed back through the earlier input frames: every frame's
    components are found the same way and their centroids moved into the last frame's vehicle
    frame with the ego poses (``inv(P[-1]) @ P[t]``), so the ego's own motion drops out; going
    back one frame at a time, the track takes the component nearest to where its current
    velocity estimate puts it (the last matched centroid minus the velocity; zero velocity for
    the first step), if that is within ``gate`` metres, and stops at the first frame without
    one. The velocity is the least-squares slope of the matched centroids against the frame
    index (metres per frame); an object matched in no earlier frame stands still.

    Args:
        masses: ``(N, 2, H, W)`` masses of the ``N >= 1`` input frames.
        mask: ``(N, H, W)`` dynamic masks (0 / 1) of the same frames.
        poses: ``(N, 4, 4)`` world_from_vehicle, metres.
        grid: the grid.
        ego_footprint: ``(x_min, x_max, y_min, y_max)`` metres; its cells never belong to an
            object.
        gate: matching distance, metres.

    Returns:
        One :class:`ObjectTrack` per component of the last frame, in label order.
    """
    masses = np.asarray(masses, dtype=np.float64)
    mask = np.asarray(mask)
    poses = np.asarray(poses, dtype=np.float64)
    n_frames = len(masses)
    ego = None if ego_footprint is None else ego_footprint_mask(grid, tuple(ego_footprint))
    labels, last_c, n = _centroids(masses[-1, 0], mask[-1], grid, ego)
    if n == 0:
        return []
    to_last = np.linalg.inv(poses[-1])
    earlier = []  # per earlier frame, newest first: centroids in the last frame's vehicle frame
    for t in range(n_frames - 2, -1, -1):
        _, c, _ = _centroids(masses[t, 0], mask[t], grid, ego)
        rel = to_last @ poses[t]
        earlier.append(c @ rel[:2, :2].T + rel[:2, 3])
    tracks = []
    for j in range(n):
        path = [last_c[j]]  # newest first
        vel = np.zeros(2)
        for cands in earlier:
            if len(cands) == 0:
                break
            guess = path[-1] - vel
            dist = np.linalg.norm(cands - guess, axis=1)
            best = int(np.argmin(dist))
            if dist[best] > gate:
                break
            path.append(cands[best])
            vel = _slope(path)
        tracks.append(
            ObjectTrack(cells=labels == j + 1, centroid=last_c[j], velocity=vel, frames=len(path))
        )
    return tracks


def _slope(path_newest_first: list[np.ndarray]) -> np.ndarray:
    """Least-squares ``d position / d frame`` ``(2,)`` of centroids given newest first."""
    p = np.asarray(path_newest_first[::-1])
    t = np.arange(len(p), dtype=np.float64)
    t -= t.mean()
    return (t[:, None] * (p - p.mean(axis=0))).sum(axis=0) / (t * t).sum()


def _translated(pose: np.ndarray, dx: float, dy: float) -> np.ndarray:
    """``pose @ T(dx, dy)``: the frame ``pose`` moved by ``(dx, dy)`` metres along its own axes."""
    return pose @ planar_pose(dx, dy, 0.0)


def constant_velocity(
    masses: torch.Tensor,
    poses: torch.Tensor,
    grid: GridSpec,
    extrap_start: int,
    *,
    mask: torch.Tensor | None = None,
    interpolation: str = "bilinear",
    ego_footprint: tuple[float, float, float, float] | None = None,
    ego_mass: float = 1.0,
    **options: Any,
) -> torch.Tensor:
    """Ego persistence for the static scene; the moving objects translated at constant velocity.

    Per window, with ``e = extrap_start``:

    1. **Objects** (:func:`object_tracks`): the 8-connected components of the dynamic mask of
       frame ``e - 1``, each with its velocity over the ground from its centroid in the input
       frames, in the vehicle frame of frame ``e - 1`` (metres per frame).
    2. **Background**: frame ``e - 1`` with the objects' cells made vacuous (what an object
       leaves behind was hidden by it; :data:`VACATED`) and the ego footprint vacuous, warped
       into each future frame's grid as :func:`ego_persistence` does.
    3. **Objects moved**: object ``j``'s masses (its cells of frame ``e - 1``) and its cell
       indicator, translated by ``k * v_j`` in the ego-compensated frame and warped into the
       ``k``-th future grid in one resampling (:func:`dpocc.eogm.fusion.warp_masses` from
       ``P[e-1] @ T(k v_j)`` to the extrapolated pose, bilinear or nearest as the dataset), are
       laid over the background: ``out = out * (1 - a_j) + o_j``, with ``a_j`` the warped
       indicator (the object's cover of the cell, in [0, 1]) and ``o_j`` the warped masses, a
       convex combination of valid masses, so ``m(O) + m(F) <= 1`` holds. Later objects lie
       over earlier ones where they meet.
    4. The ego footprint is painted again (``m(O) = ego_mass``), as in ego persistence.

    With an empty mask the result equals :func:`ego_persistence`. Failure cases (docs/
    baselines.md): an object split or merged by occlusion, one entering the grid (its visible
    centroid moves with the part that appears), a turning vehicle (translated along its
    heading's tangent), a mask that misses an object's cells.

    Args:
        masses: ``(B, T, 2, H, W)`` masses; frames ``< extrap_start`` are read.
        poses: ``(B, T, 4, 4)`` world_from_vehicle, metres; frames ``< extrap_start`` are read.
        grid: the grid of the masses.
        extrap_start: number of input frames (first predicted frame).
        mask: ``(B, T, H, W)`` dynamic masks (0 / 1); frames ``< extrap_start`` are read.
        interpolation: ``"bilinear"`` or ``"nearest"``, as ``eogm.interpolation``.
        ego_footprint: ``(x_min, x_max, y_min, y_max)`` metres, as :func:`ego_persistence`.
        ego_mass: ``m(O)`` of the painted footprint.

    Returns:
        ``(B, T - extrap_start, 2, H, W)`` float32 masses, on ``masses``' device.
    """
    check_baseline_inputs(masses, poses, extrap_start)
    if poses is None:
        raise ValueError("constant_velocity needs the ego poses (poses.npy of format version 2)")
    b, t, _, h, w = masses.shape
    if mask is None:
        raise ValueError("constant_velocity needs the dynamic masks (the batch's 'mask')")
    if tuple(mask.shape) != (b, t, h, w):
        raise ValueError(f"mask must be {(b, t, h, w)}, got shape {tuple(mask.shape)}")
    horizon = t - extrap_start
    inputs = masses[:, :extrap_start].detach().to("cpu", torch.float64).numpy()
    dyn = mask[:, :extrap_start].detach().to("cpu").numpy()
    pose_in = poses[:, :extrap_start].detach().to("cpu", torch.float64).numpy()
    ego = None if ego_footprint is None else ego_footprint_mask(grid, tuple(ego_footprint))
    out = np.empty((b, horizon, 2, h, w), dtype=np.float64)
    for i in range(b):
        tracks = object_tracks(inputs[i], dyn[i], pose_in[i], grid, ego_footprint=ego_footprint)
        last = inputs[i, -1].copy()
        layers = []
        for tr in tracks:
            layer = np.zeros((2, 2, h, w))
            layer[0] = last * tr.cells
            layer[1, 0] = tr.cells
            layers.append(layer)
        background = last.copy()
        for tr in tracks:
            background[:, tr.cells] = np.asarray(VACATED)[:, None]
        if ego is not None:
            background[:, ego] = 0.0
        future = extrapolate_poses(pose_in[i], horizon)
        here = pose_in[i, -1]
        for k in range(horizon):
            cur = warp_masses(background, here, future[k], grid, interpolation)
            for tr, layer in zip(tracks, layers, strict=True):
                dx, dy = (k + 1) * tr.velocity
                moved = warp_masses(
                    layer, _translated(here, dx, dy), future[k], grid, interpolation
                )
                cur = cur * (1.0 - moved[1, 0]) + moved[0]
            out[i, k] = cur
    if ego is not None:
        out[:, :, 0, ego] = ego_mass
        out[:, :, 1, ego] = 0.0
    return torch.from_numpy(out).to(device=masses.device, dtype=torch.float32)
