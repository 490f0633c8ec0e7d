"""Baselines: hand-computed predictions, pose extrapolation, and scoring by the metric code."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from dpocc.baselines import (
    BASELINES,
    constant_velocity,
    ego_persistence,
    extrapolate_poses,
    label_components,
    object_tracks,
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
    assert list(BASELINES) == ["persistence", "ego_persistence", "vacuous", "constant_velocity"]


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


# --- constant velocity ---------------------------------------------------------------------


def test_label_components_joins_diagonal_neighbours():
    mask = np.array(
        [
            [1, 0, 0, 1],
            [0, 1, 0, 1],
            [0, 0, 0, 0],
            [1, 1, 0, 1],
        ]
    )
    labels, n = label_components(mask)
    assert n == 4
    np.testing.assert_array_equal(labels, [[1, 0, 0, 2], [0, 1, 0, 2], [0, 0, 0, 0], [3, 3, 0, 4]])
    assert label_components(np.zeros((3, 3)))[1] == 0


def blob_window(
    h: int, w: int, cols: list[int], rows: tuple[int, int], frames: int
) -> tuple[torch.Tensor, torch.Tensor, np.ndarray, np.ndarray]:
    """A window whose input frame ``t`` holds a 2 x 2 blob (``m(O) = 0.9``, ``m(F) = 0.05``) at
    ``rows`` and columns ``cols[t], cols[t] + 1`` on a static background of distinct masses;
    later frames are garbage. Returns masses, mask (both batched, torch), background, blob."""
    background = numbered_masses(h, w) * 0.5  # m(O) = n / 200, m(F) = 0.25 - n / 200
    blob = np.array([0.9, 0.05])
    masses = np.full((frames, 2, h, w), 0.3)
    mask = np.ones((frames, h, w))  # garbage after the inputs
    r = slice(*rows)
    for t, c in enumerate(cols):
        masses[t] = background
        masses[t][:, r, c : c + 2] = blob[:, None, None]
        mask[t] = 0
        mask[t, r, c : c + 2] = 1
    return (
        torch.tensor(masses[None], dtype=torch.float32),
        torch.tensor(mask[None], dtype=torch.float32),
        background,
        blob,
    )


def test_constant_velocity_moves_a_blob_exactly():
    # Identity poses; the blob moves 1 column (x, forward) per frame over the 5 inputs.
    grid = GridSpec(6, 12, 0.5)
    masses, mask, background, blob = blob_window(6, 12, [0, 1, 2, 3, 4], (2, 4), 8)
    poses = torch.eye(4, dtype=torch.float64).expand(1, 8, 4, 4)
    tracks = object_tracks(masses[0, :5].numpy(), mask[0, :5].numpy(), poses[0, :5].numpy(), grid)
    assert len(tracks) == 1 and tracks[0].frames == 5
    np.testing.assert_allclose(tracks[0].velocity, [0.5, 0.0], atol=1e-9)  # metres per frame
    out = constant_velocity(masses, poses, grid, 5, mask=mask).double().numpy()[0]
    assert out.shape == (3, 2, 6, 12)
    for k in (1, 2, 3):
        want = background.copy()
        want[:, 2:4, 4:6] = 0.0  # where the blob was: vacuous (hidden by it)
        want[:, 2:4, 4 + k : 6 + k] = blob[:, None, None]  # k cells further
        np.testing.assert_allclose(out[k - 1], want, atol=1e-6)


def test_constant_velocity_with_an_empty_mask_is_ego_persistence():
    grid = GridSpec(4, 6, 1.0)
    footprint = (-0.6, 0.6, -0.6, 0.6)
    poses = np.stack([planar_pose(0.7 * t, 0.2 * t, 0.1 * t) for t in range(5)])
    last = numbered_masses(4, 6)
    masses, pose_t = window(last, poses, 9)
    mask = torch.zeros(1, 9, 4, 6)
    mask[0, 5:] = 1  # future masks are not read
    opts = {"ego_footprint": footprint, "ego_mass": 0.8}
    want = ego_persistence(masses, pose_t, grid, 5, **opts)
    got = constant_velocity(masses, pose_t, grid, 5, mask=mask, **opts)
    assert torch.equal(got, want)


def test_constant_velocity_keeps_a_static_object_under_a_turning_ego():
    # The ego turns 90 degrees per frame on the spot; an object standing still in the world is
    # in the mask. Its velocity over the ground is zero and the prediction is ego persistence's
    # exact permutation of the last frame, the object included.
    grid = GridSpec(3, 3, 1.0)
    poses = np.stack([planar_pose(2.0, -1.0, 0.3 + t * math.pi / 2) for t in range(5)])
    o = np.array([[1, 2, 3], [4, 5, 6], [7, 8, 9]], dtype=np.float64) / 20
    frames = []
    for t in range(5):  # the object (world-fixed) at row 1, col 2 of the last frame
        frames.append(np.rot90(np.stack([o, 0.5 - o]), k=(t - 4), axes=(1, 2)).copy())
    masses = torch.tensor(np.stack(frames + [frames[-1]] * 4)[None], dtype=torch.float32)
    mask = np.zeros((9, 3, 3))
    for t in range(5):
        mask[t] = np.rot90(np.array([[0, 0, 0], [0, 0, 1], [0, 0, 0]]), k=(t - 4))
    mask = torch.tensor(mask[None], dtype=torch.float32)
    pose_t = torch.tensor(np.concatenate([poses, np.stack([np.eye(4)] * 4)])[None])
    tracks = object_tracks(masses[0, :5].numpy(), mask[0, :5].numpy(), poses, grid)
    assert len(tracks) == 1 and tracks[0].frames == 5
    np.testing.assert_allclose(tracks[0].velocity, [0.0, 0.0], atol=1e-9)
    got = constant_velocity(masses, pose_t, grid, 5, mask=mask)
    want = ego_persistence(masses, pose_t, grid, 5)
    torch.testing.assert_close(got, want, atol=1e-6, rtol=0)
    np.testing.assert_allclose(got[0, 0, 0].numpy(), np.rot90(o), atol=1e-6)  # as above


def test_constant_velocity_object_driving_beside_a_translating_ego():
    # The ego drives 1 cell (0.5 m) forward per frame, heading 30 degrees in the world; a 2 x 2
    # blob drives beside it at 2 cells per frame, so it gains 1 column per frame in the grid
    # while the background falls back 1 column per frame.
    res, yaw = 0.5, math.radians(30)
    grid = GridSpec(6, 12, res)
    step = np.array([res * math.cos(yaw), res * math.sin(yaw)])
    poses = np.stack([planar_pose(*(np.array([3.0, -2.0]) + t * step), yaw) for t in range(5)])
    background = numbered_masses(6, 12) * 0.5
    blob = np.array([0.9, 0.05])
    masses = np.zeros((8, 2, 6, 12))
    mask = np.zeros((8, 6, 12))
    for t in range(5):  # the static background moves back with the ego: only frame 4's is read
        masses[t] = np.roll(background, -(t - 4), axis=2)
        masses[t][:, 1:3, t : t + 2] = blob[:, None, None]
        mask[t, 1:3, t : t + 2] = 1
    full = np.concatenate([poses, np.stack([np.eye(4)] * 3)])
    m_t = torch.tensor(masses[None], dtype=torch.float32)
    tracks = object_tracks(masses[:5], mask[:5], poses, grid)
    assert len(tracks) == 1 and tracks[0].frames == 5
    np.testing.assert_allclose(tracks[0].velocity, [1.0, 0.0], atol=1e-9)  # 2 cells over ground
    out = constant_velocity(
        m_t, torch.tensor(full[None]), grid, 5, mask=torch.tensor(mask[None])
    ).double()
    for k in (1, 2, 3):
        want = np.zeros_like(background)
        shifted = background.copy()
        shifted[:, 1:3, 4:6] = 0.0  # the blob's old cells, vacuous
        want[:, :, : 12 - k] = shifted[:, :, k:]  # the background falls back k columns
        want[:, 1:3, 4 + k : 6 + k] = blob[:, None, None]  # the blob gains k columns
        np.testing.assert_allclose(out[0, k - 1].numpy(), want, atol=1e-6)


def test_constant_velocity_returns_valid_masses():
    gen = torch.Generator().manual_seed(0)
    b, t, h, w = 3, 9, 10, 12
    o = torch.rand(b, t, h, w, generator=gen)
    f = (1 - o) * torch.rand(b, t, h, w, generator=gen)
    masses = torch.stack([o, f], dim=2)
    mask = (torch.rand(b, t, h, w, generator=gen) > 0.7).float()
    poses = torch.tensor(
        np.stack(
            [
                np.stack([planar_pose(0.3 * k + i, 0.1 * k, 0.05 * k * i) for k in range(t)])
                for i in range(b)
            ]
        )
    )
    grid = GridSpec(h, w, 0.5)
    for interp in ("bilinear", "nearest"):
        out = constant_velocity(
            masses,
            poses,
            grid,
            4,
            mask=mask,
            interpolation=interp,
            ego_footprint=(-0.6, 0.6, -0.6, 0.6),
        )
        assert out.shape == (b, t - 4, 2, h, w) and out.dtype == torch.float32
        assert out.min() >= 0 and (out.sum(dim=2) <= 1 + 1e-6).all()


def test_constant_velocity_needs_the_masks():
    masses = torch.zeros(1, 4, 2, 3, 3)
    poses = torch.eye(4, dtype=torch.float64).expand(1, 4, 4, 4)
    with pytest.raises(ValueError, match="dynamic masks"):
        constant_velocity(masses, poses, GridSpec(3, 3, 1.0), 2)
    with pytest.raises(ValueError, match=r"mask must be \(1, 4, 3, 3\)"):
        constant_velocity(masses, poses, GridSpec(3, 3, 1.0), 2, mask=torch.zeros(1, 3, 3, 3))
