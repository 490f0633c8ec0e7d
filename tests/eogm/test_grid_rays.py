"""Grid geometry and range-image rays."""

from __future__ import annotations

import math

import numpy as np
import pytest
from omegaconf import OmegaConf

from dpocc.conf import CONF_DIR
from dpocc.eogm.grid import EGO_FOOTPRINT, GridSpec, ego_footprint_mask
from dpocc.eogm.rays import RangeImageProjector, frame_rays
from dpocc.eogm.toy import ToyBox, ToyScene, pose_matrix, toy_calibration
from dpocc.sources.frame import Frame, range_image_to_points

PAPER = GridSpec.from_config(OmegaConf.load(CONF_DIR / "grid" / "paper.yaml"))  # the paper's grid


def test_paper_grid_cell_centres():
    g = PAPER
    assert g.shape == (128, 128)
    # docs/decisions.md, "Vehicle frame and cell indexing": centre of index i at -21.1667 + i/3 m,
    # ego at the centre.
    np.testing.assert_allclose(g.x_centers()[:3], [-21.1667, -20.8333, -20.5], atol=1e-4)
    np.testing.assert_allclose(g.x_centers(), -21.1667 + np.arange(128) / 3, atol=1e-4)
    assert g.x_min == pytest.approx(-21.3333, abs=1e-4)
    row, col, inside = g.cell_of(np.array([0.01, -0.01, 21.2, 21.4]), np.array([0.01] * 4))
    assert col.tolist()[:3] == [64, 63, 127] and inside.tolist() == [True, True, True, False]
    assert row[0] == 64


def test_small_grid_and_bad_values():
    g = GridSpec(32, 16, 0.5)
    assert g.y_centers()[0] == pytest.approx(-7.75) and g.x_centers()[-1] == pytest.approx(3.75)
    with pytest.raises(ValueError, match=r"grid\.height"):
        GridSpec(height=1, width=4, resolution=0.5)
    with pytest.raises(ValueError, match=r"grid\.resolution"):
        GridSpec(height=4, width=4, resolution=0.0)
    with pytest.raises(ValueError, match="unknown key"):
        GridSpec.from_config({"heigth": 3, "width": 4, "resolution": 0.5})
    with pytest.raises(ValueError, match=r"missing key\(s\) \['resolution'\]"):
        GridSpec.from_config({"height": 3, "width": 4})


def test_ego_footprint_cells():
    g = PAPER
    m = ego_footprint_mask(g, EGO_FOOTPRINT)
    xs, ys = g.x_centers(), g.y_centers()
    # x in [-0.8, 4.371]: centres -0.5 ... 4.1667 (15 columns); y in [-1, 1]: 6 rows.
    assert m.sum() == 15 * 6
    rows, cols = np.nonzero(m)
    assert xs[cols].min() == pytest.approx(-0.5) and xs[cols].max() == pytest.approx(4.1667, 1e-4)
    assert ys[rows].min() == pytest.approx(-5 / 6) and ys[rows].max() == pytest.approx(5 / 6)


def _random_image(rng, beams, columns, miss_fraction=0.2):
    ri = rng.uniform(1.0, 60.0, (beams, columns, 4)).astype(np.float32)
    ri[..., 0][rng.random((beams, columns)) < miss_fraction] = -1.0
    return ri


def test_projector_matches_range_image_to_points():
    rng = np.random.default_rng(0)
    cal = toy_calibration(16, yaw=math.radians(148.0))
    cal.extrinsic[:3, :3] = cal.extrinsic[:3, :3] @ _small_rotation(0.01, -0.02)
    ri = _random_image(rng, 16, 200)
    proj = RangeImageProjector(cal, 16, 200)
    rays = proj.project(ri)
    pts, miss = rays.points, rays.miss_azimuth
    ref = range_image_to_points(ri, cal)
    np.testing.assert_allclose(pts, ref[:, :3], atol=2e-5)
    d = ref[:, :2] - cal.sensor_position[:2]
    np.testing.assert_allclose(rays.azimuth, np.arctan2(d[:, 1], d[:, 0]), atol=1e-6)
    np.testing.assert_allclose(rays.reach, np.hypot(d[:, 0], d[:, 1]), atol=2e-5)
    # Misses: the beam direction's azimuth in the vehicle frame.
    rows, cols = np.nonzero(ri[..., 0] <= 0)
    probe = ri.copy()
    probe[..., 0] = 10.0
    far = range_image_to_points(probe, cal).reshape(16, 200, 4)[rows, cols, :3]
    sensor = cal.sensor_position
    np.testing.assert_allclose(
        miss, np.arctan2(far[:, 1] - sensor[1], far[:, 0] - sensor[0]), atol=1e-9
    )


def _small_rotation(roll, pitch):
    c, s = math.cos(roll), math.sin(roll)
    rx = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    c, s = math.cos(pitch), math.sin(pitch)
    ry = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return ry @ rx


@pytest.mark.parametrize("per_column", [True, False])
def test_projector_with_pixel_pose(per_column):
    rng = np.random.default_rng(1)
    cal = toy_calibration(8)
    ri = _random_image(rng, 8, 120)
    frame_pose = pose_matrix(10.0, -3.0, 0.4)
    pose = np.zeros((8, 120, 6), dtype=np.float32)
    pose[..., 0] = 0.01
    pose[..., 1] = -0.02
    pose[..., 2] = 0.4 + np.linspace(-0.02, 0.02, 120)[None, :]
    pose[..., 3] = 10.0 + np.linspace(-0.3, 0.3, 120)[None, :]
    pose[..., 4] = -3.0
    if not per_column:
        pose[..., 5] = rng.uniform(-0.01, 0.01, (8, 120))
    rays = RangeImageProjector(cal, 8, 120).project(ri, pose, frame_pose)
    ref = range_image_to_points(ri, cal, pixel_pose=pose, world_from_vehicle=frame_pose)
    np.testing.assert_allclose(rays.points, ref[:, :3], atol=2e-4)
    assert len(rays.miss_azimuth) == int((ri[..., 0] <= 0).sum())
    d = ref[:, :2] - cal.sensor_position[:2]
    np.testing.assert_allclose(rays.reach, np.hypot(d[:, 0], d[:, 1]), atol=2e-4)
    # A beam without a return points where a very far return of that pixel would lie.
    probe = ri.copy()
    probe[..., 0] = 1e5
    far = range_image_to_points(probe, cal, pixel_pose=pose, world_from_vehicle=frame_pose)
    far = far.reshape(8, 120, 4)[ri[..., 0] <= 0]
    want = np.arctan2(far[:, 1] - cal.sensor_position[1], far[:, 0] - cal.sensor_position[0])
    np.testing.assert_allclose(rays.miss_azimuth, want, atol=1e-4)


def test_rolling_shutter_points_lie_on_the_wall():
    # The ego drives at 10 m/s and turns; a static wall 12 m ahead. With the per-pixel poses
    # applied every return of the wall face lies on its plane x_world = 12.
    scene = ToyScene(
        boxes=[ToyBox((12.5, 0.0), (1.0, 30.0, 4.0))],
        ego_speed=10.0,
        ego_yaw_rate=0.3,
        ground=False,
        beams=8,
        columns=720,
        rolling_shutter=True,
    )
    f = scene.frame(3)
    assert f.range_image_pose is not None
    rays = frame_rays(f)
    world = rays.points @ f.world_from_vehicle[:3, :3].T + f.world_from_vehicle[:3, 3]
    front = np.abs(world[:, 1]) < 5.0
    assert front.sum() > 50
    np.testing.assert_allclose(world[front, 0], 12.0, atol=1e-6)
    # Without the per-pixel poses the points would be off by decimetres.
    plain = Frame(
        f.segment,
        f.timestamp_micros,
        f.world_from_vehicle,
        f.calibration,
        range_image=f.range_image,
    )
    w2 = frame_rays(plain).points @ f.world_from_vehicle[:3, :3].T + f.world_from_vehicle[:3, 3]
    assert np.abs(w2[np.abs(w2[:, 1]) < 5.0, 0] - 12.0).max() > 0.1


def test_points_frames_have_no_miss_rays():
    f = Frame("s", 0, np.eye(4), toy_calibration(4), points=np.array([[5.0, 0.0, 0.5, 1.0]]))
    rays = frame_rays(f)
    assert rays.points.shape == (1, 3) and rays.miss_azimuth.size == 0
