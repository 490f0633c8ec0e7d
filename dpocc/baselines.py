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
  (:mod:`dpocc.constant_velocity`; the shared ego-motion helpers: :mod:`dpocc.ego_motion`).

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

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import torch

from dpocc.constant_velocity import ObjectTrack, constant_velocity, label_components, object_tracks
from dpocc.ego_motion import check_baseline_inputs, extrapolate_poses, planar_pose
from dpocc.eogm.fusion import warp_masses
from dpocc.eogm.grid import GridSpec, ego_footprint_mask
from dpocc.predictors import baseline_names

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

DISPLAY_NAMES = baseline_names()  # dpocc.predictors, the one registry of predictors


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
    check_baseline_inputs(masses, poses, extrap_start)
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
    check_baseline_inputs(masses, poses, extrap_start)
    b, t, _, h, w = masses.shape
    return torch.zeros((b, t - extrap_start, 2, h, w), dtype=torch.float32, device=masses.device)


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
    check_baseline_inputs(masses, poses, extrap_start)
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
