"""Baselines: hand-computed predictions, pose extrapolation, and scoring by the metric code."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from dpocc.baselines import (
    BASELINES,
    ego_persistence,
    extrapolate_poses,
    options_from_manifest,
    persistence,
    planar_pose,
    vacuous,
)
from dpocc.eogm.grid import GridSpec
from dpocc.metrics import metric_results, metric_set, score_batch


def numbered_masses(h: int, w: int) -> np.ndarray:
    """``(2, H, W)`` valid masses, every cell different: m(O) = n / 100, m(F) = 0.5 - n / 100."""
    n = np.arange(1, h * w + 1, dtype=np.float64).reshape(h, w)
    return np.stack([n / 100, 0.5 - n / 100])


def window(last: np.ndarray, poses: np.ndarray, frames: int) -> tuple[torch.Tensor, torch.Tensor]:
    """A one-window batch of ``frames`` frames whose inputs all equal ``last`` and whose later
    frames are garbage (baselines must not read them)."""
    masses = np.broadcast_to(last, (frames, *last.shape)).copy()
    masses[len(poses) :] = 0.3
    full = np.concatenate([poses, np.broadcast_to(np.eye(4) * 7, (frames - len(poses), 4, 4))])
    return torch.tensor(masses[None], dtype=torch.float32), torch.tensor(full[None])


def test_registry():
    assert list(BASELINES) == ["persistence", "ego_persistence", "vacuous"]


def test_persistence_repeats_the_last_input():
    grid = GridSpec(2, 3, 0.5)
    masses = torch.zeros(1, 5, 2, 2, 3)
    masses[0, 1, 0] = torch.tensor([[0.9, 0.0, 0.2], [0.1, 0.5, 0.0]])  # last input (frame 1)
    masses[0, 1, 1] = torch.tensor([[0.0, 0.8, 0.7], [0.6, 0.5, 0.0]])
    masses[0, 0] = 0.4  # an earlier input, not used
    masses[0, 2:] = 0.25  # the future, not used
    poses = torch.eye(4, dtype=torch.float64).expand(1, 5, 4, 4)
    out = persistence(masses, poses, grid, 2)
    assert out.shape == (1, 3, 2, 2, 3) and out.dtype == torch.float32
    for k in range(3):
        assert torch.equal(out[0, k], masses[0, 1])


def test_vacuous_is_all_zeros():
    masses = torch.rand(2, 6, 2, 3, 4)
    out = vacuous(masses, None, GridSpec(3, 4, 1 / 3), 5)
    assert out.shape == (2, 1, 2, 3, 4)
    assert torch.count_nonzero(out) == 0


def test_ego_persistence_forward_translation_shifts_whole_cells():
    # 1 cell (0.5 m) forward per frame, heading 30 degrees in the world: in the grid (x forward
    # = columns), the scene moves back 1 column per frame and vacuous cells enter at the front.
    res, yaw = 0.5, math.radians(30)
    grid = GridSpec(4, 6, res)
    step = (res * math.cos(yaw), res * math.sin(yaw))
    poses = np.stack([planar_pose(3 + t * step[0], -2 + t * step[1], yaw) for t in range(5)])
    last = numbered_masses(4, 6)
    masses, pose_t = window(last, poses, 8)
    out = ego_persistence(masses, pose_t, grid, 5)
    assert out.shape == (1, 3, 2, 4, 6)
    for k in (1, 2, 3):
        want = np.zeros_like(last)
        want[:, :, : 6 - k] = last[:, :, k:]
        np.testing.assert_allclose(out[0, k - 1].numpy(), want, atol=1e-7)
    # Spelled out for frame 5 (k = 1), row 0 of m(O): cells 2..6 of the last input, then vacuous.
    np.testing.assert_allclose(out[0, 0, 0, 0].numpy(), [0.02, 0.03, 0.04, 0.05, 0.06, 0.0])


def test_ego_persistence_rotation_is_an_exact_permutation():
    # Turning left 90 degrees per frame on the spot (square grid, ego at its centre).
    grid = GridSpec(3, 3, 1.0)
    poses = np.stack([planar_pose(2.0, -1.0, 0.3 + t * math.pi / 2) for t in range(5)])
    o = np.array([[1, 2, 3], [4, 5, 6], [7, 8, 9]], dtype=np.float64) / 20
    last = np.stack([o, 0.5 - o])
    masses, pose_t = window(last, poses, 9)
    out = ego_persistence(masses, pose_t, grid, 5).double().numpy()[0]
    # After the left turn, what was ahead (row 1, col 2: 6) lies to the right (row 0, col 1).
    np.testing.assert_allclose(
        out[0, 0], np.array([[3, 6, 9], [2, 5, 8], [1, 4, 7]]) / 20, atol=1e-7
    )
    np.testing.assert_allclose(
        out[1, 0], np.array([[9, 8, 7], [6, 5, 4], [3, 2, 1]]) / 20, atol=1e-7
    )
    np.testing.assert_allclose(out[2, 0], np.rot90(o, 3), atol=1e-7)
    np.testing.assert_allclose(out[3, 0], o, atol=1e-7)  # a full turn
    np.testing.assert_allclose(out[:, 1], 0.5 - out[:, 0], atol=1e-7)  # m(F) moved alike


def test_ego_footprint_is_repainted_and_what_it_hid_is_vacuous():
    grid = GridSpec(4, 6, 1.0)  # cell centres x = -2.5 .. 2.5, y = -1.5 .. 1.5
    footprint = (-0.6, 0.6, -0.6, 0.6)  # rows 1, 2 and columns 2, 3
    poses = np.stack([planar_pose(float(t), 0.0, 0.0) for t in range(3)])  # 1 cell per frame
    last = numbered_masses(4, 6)
    last[0, 1:3, 2:4], last[1, 1:3, 2:4] = 1.0, 0.0  # the footprint as the eOGMs paint it
    masses, pose_t = window(last, poses, 4)
    out = ego_persistence(masses, pose_t, grid, 3, ego_footprint=footprint, ego_mass=1.0)
    got = out[0, 0].double().numpy()
    want = np.zeros_like(last)
    want[:, :, :5] = last[:, :, 1:]
    want[:, 1:3, 1] = 0.0  # came from under the ego (column 2 of the last input)
    want[0, 1:3, 2:4], want[1, 1:3, 2:4] = 1.0, 0.0  # the ego is still there
    np.testing.assert_allclose(got, want, atol=1e-7)


def test_constant_speed_and_yaw_rate_follow_the_circle():
    v, w, dt = 8.0, 0.4, 0.1  # m/s, rad/s, s
    radius = v / w

    def arc(t: float) -> np.ndarray:
        return planar_pose(10 + radius * math.sin(w * t), 5 + radius * (1 - math.cos(w * t)), w * t)

    past = np.stack([arc(k * dt) for k in range(5)])
    future = extrapolate_poses(past, 15)
    want = np.stack([arc((5 + k) * dt) for k in range(15)])
    np.testing.assert_allclose(future, want, atol=1e-9)
    # A straight line at constant speed, and a standing ego from a single frame.
    line = np.stack([planar_pose(0.8 * t, 0.0, 0.0) for t in range(3)])
    np.testing.assert_allclose(extrapolate_poses(line, 2)[:, 0, 3], [2.4, 3.2])
    np.testing.assert_array_equal(extrapolate_poses(line[:1], 3), np.stack([line[0]] * 3))


def test_options_from_manifest():
    manifest = {
        "grid": {"height": 8, "width": 6, "resolution": 0.25},
        "settings": {
            "eogm": {
                "interpolation": "nearest",
                "ego_footprint": [-0.8, 4.371, -1.0, 1.0],
                "measurement": {"ego_mass": 0.9},
            }
        },
    }
    grid, opts = options_from_manifest(manifest)
    assert grid == GridSpec(8, 6, 0.25)
    assert opts == {
        "interpolation": "nearest",
        "ego_footprint": (-0.8, 4.371, -1.0, 1.0),
        "ego_mass": 0.9,
    }
    assert options_from_manifest({"grid": manifest["grid"]})[1] == {"interpolation": "bilinear"}


def test_bad_arguments_are_refused():
    masses = torch.zeros(1, 4, 2, 3, 3)
    with pytest.raises(ValueError, match="extrap_start"):
        persistence(masses, None, GridSpec(3, 3, 1 / 3), 4)
    with pytest.raises(ValueError, match=r"poses must be \(1, 4, 4, 4\)"):
        ego_persistence(masses, torch.zeros(1, 3, 4, 4), GridSpec(3, 3, 1 / 3), 2)


def test_persistence_scored_by_the_metric_code_equals_a_hand_computation():
    # Two windows of 4 frames on a 2 x 2 grid, 2 inputs, 2 predicted. p(O) = m(O) + m(u) / 2.
    masses = torch.zeros(2, 4, 2, 2, 2)
    # Window 0: last input p = [[1, 0], [0.5, 0.5]].
    masses[0, 1, 0, 0, 0] = 1.0
    masses[0, 1, 1, 0, 1] = 1.0
    # Frame 2: p = [[1, 1], [0.5, 0]]: squared errors 0, 1, 0, 0.25 -> MSE 0.3125.
    masses[0, 2, 0, 0, :] = 1.0
    masses[0, 2, 1, 1, 1] = 1.0
    # Frame 3: vacuous, p = 0.5: errors 0.25, 0.25, 0, 0 -> MSE 0.125.
    # Window 1: last input vacuous; frame 2 vacuous (MSE 0), frame 3 occupied (MSE 0.25).
    masses[1, 3, 0] = 1.0
    mask = torch.zeros(2, 4, 2, 2)
    mask[0, 2, 0, 1] = 1.0  # one dynamic cell, error 1: dynamic MSE 1 / 4
    pred = persistence(masses, None, GridSpec(2, 2, 1 / 3), 2)
    metrics = metric_set(2)
    score_batch(masses[:, 2:], mask[:, 2:], pred, metrics)
    res = metric_results(metrics)
    mse = res["mse"]
    assert mse["per_step"] == pytest.approx([(0.3125 + 0) / 2, (0.125 + 0.25) / 2])
    assert mse["per_step_se"] == pytest.approx([0.3125 / 2, 0.125 / 2])  # n = 2: |a - b| / 2
    assert mse["mean"] == pytest.approx((0.15625 + 0.1875) / 2)
    assert mse["se"] == pytest.approx((0.1875 - 0.15625) / 2)
    assert mse["count"] == [2, 2]
    assert res["dynamic_mse"]["per_step"] == pytest.approx([0.25 / 2, 0.0])
    assert res["dynamic_cell_mse"]["count"] == [1, 0]  # frames without dynamic cells left out
