"""LiDAR geometry with hand-computed answers and agreement with range_image_to_points."""

import math

import numpy as np
import pytest

from dpocc.sources.frame import points_to_range_image, range_image_to_points
from dpocc.sources.sim import Ground, LidarModel, Primitives
from dpocc.sources.sim.lidar import HIT_GROUND, HIT_OBJECT, pose_matrix

NOISELESS = {"range_noise_m": 0.0, "dropout_prob": 0.0, "far_dropout_prob": 0.0}
SENSOR = np.array([1.43, 0.0, 2.184])


def static_scan(model, prims, ground=None, pose=(0, 0, 0, 0, 0, 0)):
    pose = np.asarray(pose, float)
    col = np.tile(pose, (model.columns, 1))
    rng = np.random.default_rng(0)
    return model.scan(prims, ground or Ground.flat(), col, pose_matrix(*pose), rng)


@pytest.fixture(scope="module")
def model():
    return LidarModel({"columns": 720, **NOISELESS})


def test_calibration_matches_waymo_top(model):
    cal = model.calibration
    np.testing.assert_allclose(cal.extrinsic[:3, 3], SENSOR)
    assert math.degrees(math.atan2(cal.extrinsic[1, 0], cal.extrinsic[0, 0])) == pytest.approx(
        148.0
    )
    inc = np.degrees(cal.beam_inclinations)
    assert len(inc) == 64 and np.all(np.diff(inc) > 0)
    assert inc[0] == pytest.approx(-17.6) and inc[-1] == pytest.approx(2.4)


def test_beam_hits_box_face_at_hand_computed_distance(model):
    # a wall whose face is the plane x = 21.43 (20 m ahead of the sensor), 3 m tall
    face = 21.43
    prims = Primitives.box(face + 0.5, 0.0, 0.0, 1.0, 6.0, 0.0, 3.0, obj=0)
    s = static_scan(model, prims)
    w = model.columns
    checked = 0
    for c in (w // 2 - 1, w // 2, w // 2 + 3):
        az = ((w - c - 0.5) / w * 2 - 1) * math.pi  # vehicle-frame azimuth (yaw cancels)
        for r in range(64):
            inc = model.row_inc[r]
            expect = (face - SENSOR[0]) / (math.cos(az) * math.cos(inc))
            z = SENSOR[2] + expect * math.sin(inc)
            y = expect * math.sin(az) * math.cos(inc)
            if 0.05 < z < 2.95 and abs(y) < 2.9:
                assert s.hit_obj[r, c] == 0
                assert s.range_image[r, c, 0] == pytest.approx(expect, abs=2e-4)
                checked += 1
    assert checked > 20


def test_ground_range_follows_inclination(model):
    s = static_scan(model, Primitives.empty())
    for r in range(64):
        inc = model.row_inc[r]
        rng = s.range_image[r, :, 0]
        expect = SENSOR[2] / math.sin(-inc) if inc < 0 else math.inf
        if expect <= model.cfg.max_range_m:
            assert np.all(s.hit_kind[r] == HIT_GROUND)
            np.testing.assert_allclose(rng, expect, rtol=2e-5)
        else:
            assert np.all(rng == -1.0)


def test_object_behind_another_gets_no_points(model):
    near = Primitives.box(10.0, 0.0, 0.0, 1.0, 4.0, 0.0, 3.0, obj=0)
    # smaller and farther, entirely inside the near box's shadow
    far = Primitives.box(30.0, 0.0, 0.0, 1.0, 4.0, 0.0, 2.0, obj=1)
    s_both = static_scan(model, Primitives.concat([near, far]))
    s_far = static_scan(model, far)
    assert (s_far.hit_obj == 1).sum() > 50  # visible on its own
    assert (s_both.hit_obj == 1).sum() == 0
    assert (s_both.hit_obj == 0).sum() > 50
    # the shadow: ground behind the near box is not seen either
    pts = range_image_to_points(s_both.range_image, model.calibration)
    shadow = (pts[:, 0] > 12) & (np.abs(pts[:, 1]) < 0.5 * (pts[:, 0] - SENSOR[0]) * 2 / 8.57 - 0.3)
    assert shadow.sum() == 0


def test_cylinder_and_ellipsoid_distances(model):
    # a pole of radius 0.5 centred 15 m ahead of the sensor: forward ray hits at 14.5 m
    pole = Primitives.cylinder(SENSOR[0] + 15.0, 0.0, 0.5, 0.0, 6.0, obj=0)
    s = static_scan(model, pole)
    w = model.columns
    c = w // 2
    az = ((w - c - 0.5) / w * 2 - 1) * math.pi
    r = int(np.argmin(np.abs(model.row_inc)))  # the most horizontal beam
    inc = model.row_inc[r]
    # ray-circle intersection in the horizontal plane, then scale by the inclination
    b = 15.0 * math.cos(az)
    horiz = b - math.sqrt(b * b - (15.0**2 - 0.25))
    assert s.hit_obj[r, c] == 0
    assert s.range_image[r, c, 0] == pytest.approx(horiz / math.cos(inc), abs=2e-4)
    crown = Primitives.ellipsoid(SENSOR[0] + 15.0, 0.0, 2.0, 0.5, 4.5, obj=0)
    s2 = static_scan(model, crown)
    pts, pix = range_image_to_points(s2.range_image, model.calibration, return_pixels=True)
    mine = s2.hit_obj[pix[:, 0], pix[:, 1]] == 0
    assert mine.sum() > 0
    p = pts[mine, :3].astype(np.float64)
    val = ((p[:, 0] - SENSOR[0] - 15.0) ** 2 + p[:, 1] ** 2) / 4.0 + (p[:, 2] - 2.5) ** 2 / 4.0
    np.testing.assert_allclose(val, 1.0, atol=2e-3)


def test_rolling_shutter_points_lie_on_surfaces():
    """A moving, turning ego: every reconstructed point lies on the surface it hit."""
    m = LidarModel({"columns": 900, **NOISELESS})
    w = m.columns
    t = m.col_offset_s
    speed, yaw_rate = 12.0, 0.5
    yaw = yaw_rate * t
    x = speed * t
    col = np.stack([np.zeros(w), np.zeros(w), yaw, x, 0.3 * x, np.zeros(w)], axis=1)
    frame = pose_matrix(0, 0, 0, 0, 0, 0)
    wall = Primitives.box(0.0, 12.0, 0.0, 60.0, 1.0, 0.0, 8.0, obj=0)  # face y = 11.5
    s = m.scan(wall, Ground.flat(), col, frame, np.random.default_rng(0))
    assert not np.allclose(s.pixel_pose[0, 0], s.pixel_pose[0, -1])
    pts, pix = range_image_to_points(
        s.range_image, m.calibration, s.pixel_pose, frame, return_pixels=True
    )
    kind = s.hit_kind[pix[:, 0], pix[:, 1]]
    face = kind == HIT_OBJECT
    assert face.sum() > 500
    np.testing.assert_allclose(pts[face, 1], 11.5, atol=2e-3)
    np.testing.assert_allclose(pts[kind == HIT_GROUND, 2], 0.0, atol=2e-3)
    # ignoring the per-pixel pose would put the wall elsewhere
    naive = range_image_to_points(s.range_image, m.calibration)
    assert np.abs(naive[face, 1] - 11.5).max() > 0.1


def test_range_image_points_round_trip():
    m = LidarModel({"columns": 500, **NOISELESS})
    w = m.columns
    t = m.col_offset_s
    col = np.stack(
        [np.full(w, 0.01), np.full(w, -0.02), 0.3 + 0.4 * t, 8 * t, 2 * t, 0.1 + t], axis=1
    )
    frame = pose_matrix(0.01, -0.02, 0.3, 0.0, 0.0, 0.1)
    prims = Primitives.concat(
        [
            Primitives.box(15.0, 5.0, 0.4, 4.5, 1.8, 0.0, 1.5, obj=0),
            Primitives.cylinder(-8.0, -6.0, 0.3, 0.0, 5.0, obj=1),
        ]
    )
    g = Ground(slope=(0.01, -0.005), waves=[(0.05, 0.2, 0.1, 0.3)])
    s = m.scan(prims, g, col, frame, np.random.default_rng(1))
    pts = range_image_to_points(s.range_image, m.calibration, s.pixel_pose, frame)
    back = points_to_range_image(pts, m.calibration, 64, w, s.pixel_pose, frame)
    valid = s.range_image[..., 0] > 0
    assert np.array_equal(valid, back[..., 0] > 0)
    np.testing.assert_allclose(back[..., 0][valid], s.range_image[..., 0][valid], atol=1e-4)
    np.testing.assert_allclose(back[..., 1][valid], s.range_image[..., 1][valid])
    # and without per-pixel poses
    pts2 = range_image_to_points(s.range_image, m.calibration)
    back2 = points_to_range_image(pts2, m.calibration, 64, w)
    np.testing.assert_allclose(back2[..., 0][valid], s.range_image[..., 0][valid], atol=1e-4)


def test_ground_slope_and_curb():
    m = LidarModel({"columns": 360, **NOISELESS})
    # a street along x of half width 5 m: beyond |y| = 5 the surface is 0.15 m higher
    g = Ground(slope=(0.02, 0.0), curb_height=0.15, streets=[(0, 0.0, 5.0)])
    s = static_scan(m, Primitives.empty(), g)
    pts, _pix = range_image_to_points(s.range_image, m.calibration, return_pixels=True)
    z = pts[:, 2].astype(np.float64)
    expect = 0.02 * pts[:, 0] + 0.15 * (np.abs(pts[:, 1]) >= 5.0)
    top = np.abs(np.abs(pts[:, 1]) - 5.0) > 0.05
    np.testing.assert_allclose(z[top], expect[top], atol=3e-3)
    # curb faces: points on the vertical face |y| = 5 between the two levels
    face = (np.abs(np.abs(pts[:, 1]) - 5.0) < 0.01) & (z > 0.02 * pts[:, 0] + 0.01)
    assert face.sum() > 0
