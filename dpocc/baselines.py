"""Predictors without learning, scored like the networks (see docs/baselines.md).

Every baseline maps the window's masses and ego poses to the predicted frames:

- ``persistence``: the last input eOGM, repeated for every predicted frame;
- ``ego_persistence``: the last input eOGM moved into each future frame's grid by the ego motion
  extrapolated at constant speed and yaw rate (:func:`extrapolate_poses`), with the same backward
  warp as the eOGM filter (:func:`dpocc.eogm.fusion.warp_masses`); cells coming from outside the
  grid are vacuous;
- ``vacuous``: ``m(O) = m(F) = 0`` everywhere.

Call signature (:data:`BASELINES` maps a name to one)::

    fn(masses, poses, grid, extrap_start, *, interpolation="bilinear", ego_footprint=None,
       ego_mass=1.0) -> (B, T - extrap_start, 2, H, W) float32

with ``masses (B, T, 2, H, W)`` (frames ``0 .. extrap_start - 1`` are the inputs; the later ones
are not read), ``poses (B, T, 4, 4)`` world_from_vehicle (metres; only the input frames' poses
are read) and ``grid`` a :class:`dpocc.eogm.GridSpec`. :func:`options_from_manifest` reads the
grid and the options from a dataset's manifest.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import torch

from dpocc.eogm.fusion import warp_masses
from dpocc.eogm.grid import GridSpec, ego_footprint_mask

__all__ = [
    "BASELINES",
    "DISPLAY_NAMES",
    "ego_persistence",
    "extrapolate_poses",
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
}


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


Baseline = Callable[..., torch.Tensor]

BASELINES: dict[str, Baseline] = {
    "persistence": persistence,
    "ego_persistence": ego_persistence,
    "vacuous": vacuous,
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
) -> torch.Tensor:
    """Run the baseline ``name`` with the grid and options of ``manifest``.

    Returns:
        ``(B, T - extrap_start, 2, H, W)`` float32 predicted masses.
    """
    if name not in BASELINES:
        raise KeyError(f"unknown baseline {name!r}; known: {sorted(BASELINES)}")
    grid, options = options_from_manifest(manifest)
    return BASELINES[name](masses, poses, grid, extrap_start, **options)
