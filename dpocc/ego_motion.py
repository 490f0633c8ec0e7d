"""The ego motion the baselines extrapolate, and the checks of their inputs.

Poses are ``(..., 4, 4)`` world_from_vehicle transforms, metres and radians.
"""

from __future__ import annotations

import math

import numpy as np
import torch

__all__ = ["check_baseline_inputs", "extrapolate_poses", "planar_pose"]


def check_baseline_inputs(
    masses: torch.Tensor, poses: torch.Tensor | None, extrap_start: int
) -> None:
    """Check a baseline's ``masses (B, T, 2, H, W)``, ``poses (B, T, 4, 4)`` (or None) and
    ``extrap_start``; raise ValueError naming what is wrong."""
    if masses.ndim != 5 or masses.shape[2] != 2:
        raise ValueError(f"masses must be (B, T, 2, H, W), got shape {tuple(masses.shape)}")
    b, t = masses.shape[:2]
    if not isinstance(extrap_start, int) or not 1 <= extrap_start < t:
        raise ValueError(
            f"extrap_start must be an integer in [1, T) with T = {t}, got {extrap_start!r}"
        )
    if poses is not None and tuple(poses.shape) != (b, t, 4, 4):
        raise ValueError(f"poses must be {(b, t, 4, 4)}, got shape {tuple(poses.shape)}")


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
