"""Predictors without learning, scored like the networks (see docs/baselines.md).

Every baseline maps the window's masses and ego poses to the predicted frames:

- ``persistence``: the last input eOGM, repeated for every predicted frame;
- ``ego_persistence``: the last input eOGM moved into each future frame's grid by the ego motion
  extrapolated at constant speed and yaw rate (:func:`extrapolate_poses`), with the same backward
  warp as the eOGM filter (:func:`dpocc.eogm.fusion.warp_masses`); cells coming from outside the
  grid are vacuous;
- ``vacuous``: ``m(O) = m(F) = 0`` everywhere;
- ``constant_velocity``: the static part of the scene as ego persistence, and each moving object
  (an 8-connected component of the last input frame's dynamic mask) translated at the velocity
  its centroid had over the input frames, in the ego-motion-compensated frame
  (:func:`constant_velocity`, :func:`object_tracks`).

Call signature (:data:`BASELINES` maps a name to one)::

    fn(masses, poses, grid, extrap_start, *, mask=None, interpolation="bilinear",
       ego_footprint=None, ego_mass=1.0) -> (B, T - extrap_start, 2, H, W) float32

with ``masses (B, T, 2, H, W)`` (frames ``0 .. extrap_start - 1`` are the inputs; the later ones
are not read), ``poses (B, T, 4, 4)`` world_from_vehicle (metres; only the input frames' poses
are read), ``mask (B, T, H, W)`` the dynamic masks (0 / 1; only the input frames' are read, and
only by ``constant_velocity``) and ``grid`` a :class:`dpocc.eogm.GridSpec`.
:func:`options_from_manifest` reads the grid and the options from a dataset's manifest.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from dpocc.eogm.fusion import warp_masses
from dpocc.eogm.grid import GridSpec, ego_footprint_mask

__all__ = [
    "BASELINES",
    "DISPLAY_NAMES",
    "ObjectTrack",
    "constant_velocity",
    "ego_persistence",
    "extrapolate_poses",
    "label_components",
    "object_tracks",
    "options_from_manifest",
    "persistence",
    "planar_pose",
    "predict",
    "vacuous",
]

DISPLAY_NAMES = {
    "persistence": "Persistence",
    "ego_persistence": "Ego persistence",
    "vacuous": "Vacuous",
    "constant_velocity": "Constant velocity",
}

VACATED = (0.0, 0.0)
"""``(m(O), m(F))`` given by :func:`constant_velocity` to the cells a moving object covers in
the last input frame before it is moved: vacuous, since the object hid what lies under it
(docs/decisions.md, "Constant-velocity baseline")."""


def _check(masses: torch.Tensor, poses: torch.Tensor | None, extrap_start: int) -> None:
    if masses.ndim != 5 or masses.shape[2] != 2:
        raise ValueError(f"masses must be (B, T, 2, H, W), got shape {tuple(masses.shape)}")
    b, t = masses.shape[:2]
    if not isinstance(extrap_start, int) or not 1 <= extrap_start < t:
        raise ValueError(
            f"extrap_start must be an integer in [1, T) with T = {t}, got {extrap_start!r}"
        )
    if poses is not None and tuple(poses.shape) != (b, t, 4, 4):
        raise ValueError(f"poses must be {(b, t, 4, 4)}, got shape {tuple(poses.shape)}")


def persistence(
    masses: torch.Tensor,
    poses: torch.Tensor | None,
    grid: GridSpec,
    extrap_start: int,
    **options: Any,
) -> torch.Tensor:
    """The last input frame ``masses[:, extrap_start - 1]`` for each of the ``T - extrap_start``
    predicted frames.

    Returns:
        ``(B, T - extrap_start, 2, H, W)`` float32 masses, on ``masses``' device.
    """
    _check(masses, poses, extrap_start)
    horizon = masses.shape[1] - extrap_start
    last = masses[:, extrap_start - 1 : extrap_start].float()
    return last.expand(-1, horizon, -1, -1, -1).clone()


def vacuous(
    masses: torch.Tensor,
    poses: torch.Tensor | None,
    grid: GridSpec,
    extrap_start: int,
    **options: Any,
) -> torch.Tensor:
    """Total ignorance: ``m(O) = m(F) = 0`` (pignistic ``p(O) = 0.5``) in every cell.

    Returns:
        ``(B, T - extrap_start, 2, H, W)`` float32 zeros, on ``masses``' device.
    """
    _check(masses, poses, extrap_start)
    b, t, _, h, w = masses.shape
    return torch.zeros((b, t - extrap_start, 2, h, w), dtype=torch.float32, device=masses.device)


def planar_pose(x: float, y: float, yaw: float) -> np.ndarray:
    """``(4, 4)`` float64 rigid transform: rotation ``yaw`` (radians, about z) then translation
    ``(x, y, 0)`` metres."""
    c, s = math.cos(yaw), math.sin(yaw)
    pose = np.eye(4)
    pose[:2, :2] = [[c, -s], [s, c]]
    pose[0, 3], pose[1, 3] = x, y
    return pose


def extrapolate_poses(poses: np.ndarray, steps: int) -> np.ndarray:
    """Future poses at constant speed and yaw rate, from the last two of ``poses``.

    The planar motion between the last two frames, ``D = inv(P[-2]) @ P[-1]`` reduced to its
    ``(dx, dy, dyaw)`` in the vehicle frame of ``P[-2]``, is repeated: ``P[-1 + k] = P[-1] @
    D^k``. Repeating one body-frame step keeps the speed ``|(dx, dy)| / dt`` and the yaw rate
    ``dyaw / dt`` constant: the ego drives along a circular arc (a straight line when ``dyaw =
    0``), sampled at the frame times. Roll, pitch and height of the step are dropped (the grid is
    planar; the warp reads only the ground-plane part of the relative pose). With a single input
    frame the ego is taken to stand still.

    Args:
        poses: ``(N, 4, 4)`` world_from_vehicle of the input frames, metres, ``N >= 1``.
        steps: number of future frames.

    Returns:
        ``(steps, 4, 4)`` float64 world_from_vehicle of the frames ``N .. N + steps - 1``.
    """
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4) or len(poses) < 1:
        raise ValueError(f"poses must be (N >= 1, 4, 4), got shape {poses.shape}")
    last = poses[-1]
    if len(poses) == 1:
        return np.broadcast_to(last, (steps, 4, 4)).copy()
    rel = np.linalg.inv(poses[-2]) @ last
    step = planar_pose(rel[0, 3], rel[1, 3], math.atan2(rel[1, 0], rel[0, 0]))
    out = np.empty((steps, 4, 4))
    cur = last
    for k in range(steps):
        cur = cur @ step
        out[k] = cur
    return out


def ego_persistence(
    masses: torch.Tensor,
    poses: torch.Tensor,
    grid: GridSpec,
    extrap_start: int,
    *,
    interpolation: str = "bilinear",
    ego_footprint: tuple[float, float, float, float] | None = None,
    ego_mass: float = 1.0,
    **options: Any,
) -> torch.Tensor:
    """The last input frame, moved into each future frame's grid by the extrapolated ego motion.

    The future poses come from :func:`extrapolate_poses` on the input frames' poses; frame
    ``extrap_start - 1 + k`` is the last input warped from its pose to the ``k``-th future pose
    with :func:`dpocc.eogm.fusion.warp_masses` (backward warp, one resampling per predicted
    frame, cells whose source lies outside the grid vacuous), as the eOGM filter moves its
    posterior.

    Args:
        masses: ``(B, T, 2, H, W)`` masses; frames ``< extrap_start`` are read.
        poses: ``(B, T, 4, 4)`` world_from_vehicle, metres; frames ``< extrap_start`` are read.
        grid: the grid of the masses.
        extrap_start: number of input frames (first predicted frame).
        interpolation: ``"bilinear"`` or ``"nearest"``, as ``eogm.interpolation``.
        ego_footprint: ``(x_min, x_max, y_min, y_max)`` metres of the ego footprint painted on
            the eOGMs (``m(O) = ego_mass``), or None when none is painted. Its cells are made
            vacuous before the warp (what lies under the ego is unknown) and painted again on
            every predicted frame, where the ego still is.
        ego_mass: ``m(O)`` of the painted footprint.

    Returns:
        ``(B, T - extrap_start, 2, H, W)`` float32 masses, on ``masses``' device.
    """
    _check(masses, poses, extrap_start)
    if poses is None:
        raise ValueError("ego_persistence needs the ego poses (poses.npy of format version 2)")
    b, t, _, h, w = masses.shape
    horizon = t - extrap_start
    last = masses[:, extrap_start - 1].detach().to("cpu", torch.float64).numpy().copy()
    pose_in = poses[:, :extrap_start].detach().to("cpu", torch.float64).numpy()
    ego = None if ego_footprint is None else ego_footprint_mask(grid, tuple(ego_footprint))
    if ego is not None:
        last[:, :, ego] = 0.0
    out = np.empty((b, horizon, 2, h, w), dtype=np.float64)
    for i in range(b):
        future = extrapolate_poses(pose_in[i], horizon)
        for k in range(horizon):
            out[i, k] = warp_masses(last[i], pose_in[i, -1], future[k], grid, interpolation)
    if ego is not None:
        out[:, :, 0, ego] = ego_mass
        out[:, :, 1, ego] = 0.0
    return torch.from_numpy(out).to(device=masses.device, dtype=torch.float32)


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
    _check(masses, poses, extrap_start)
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


Baseline = Callable[..., torch.Tensor]

BASELINES: dict[str, Baseline] = {
    "persistence": persistence,
    "ego_persistence": ego_persistence,
    "vacuous": vacuous,
    "constant_velocity": constant_velocity,
}


def options_from_manifest(manifest: Mapping[str, Any]) -> tuple[GridSpec, dict[str, Any]]:
    """The grid and the baseline options of a dataset.

    Args:
        manifest: a dataset manifest (:func:`dpocc.shards.load_manifest`).

    Returns:
        ``(grid, options)``: the manifest's grid and ``interpolation``, ``ego_footprint``,
        ``ego_mass`` from the eOGM settings it was generated with (defaults: bilinear, no
        footprint, 1.0, for datasets written without eOGM settings).
    """
    g = manifest["grid"]
    grid = GridSpec(int(g["height"]), int(g["width"]), float(g["resolution"]))
    eogm = (manifest.get("settings") or {}).get("eogm") or {}
    options: dict[str, Any] = {"interpolation": eogm.get("interpolation", "bilinear")}
    if eogm.get("ego_footprint") is not None:
        options["ego_footprint"] = tuple(float(v) for v in eogm["ego_footprint"])
        options["ego_mass"] = float((eogm.get("measurement") or {}).get("ego_mass", 1.0))
    return grid, options


def predict(
    name: str,
    masses: torch.Tensor,
    poses: torch.Tensor,
    manifest: Mapping[str, Any],
    extrap_start: int,
    mask: torch.Tensor | None = None,
) -> torch.Tensor:
    """Run the baseline ``name`` with the grid and options of ``manifest``.

    Args:
        name: a key of :data:`BASELINES`.
        masses: ``(B, T, 2, H, W)`` masses.
        poses: ``(B, T, 4, 4)`` world_from_vehicle, metres.
        manifest: the dataset's manifest (grid and eOGM settings).
        extrap_start: number of input frames.
        mask: ``(B, T, H, W)`` dynamic masks (``constant_velocity`` needs them; the others
            ignore them).

    Returns:
        ``(B, T - extrap_start, 2, H, W)`` float32 predicted masses.
    """
    if name not in BASELINES:
        raise KeyError(f"unknown baseline {name!r}; known: {sorted(BASELINES)}")
    grid, options = options_from_manifest(manifest)
    return BASELINES[name](masses, poses, grid, extrap_start, mask=mask, **options)
