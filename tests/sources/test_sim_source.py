"""SimSource contract, determinism, configuration and labels."""

import itertools
import math
import multiprocessing as mp
import pickle
from pathlib import Path

import numpy as np
import pytest

from dpocc.sources.frame import Frame, ObjectType, range_image_to_points
from dpocc.sources.sim import ConfigError, SimSource
from dpocc.sources.sim.geometry import wrap_angle

COLS = 240
FRAMES = 12
ROOT = Path(__file__).resolve().parents[2]


def small(seed=0, **kw):
    lidar = {"columns": COLS, **kw.pop("lidar", {})}
    return SimSource(num_segments=3, seed=seed, frames_per_segment=FRAMES, lidar=lidar, **kw)


@pytest.fixture(scope="module")
def seg():
    return small().segment("sim-0-0001")


@pytest.fixture(scope="module")
def frames(seg):
    return [seg.frame(k, return_truth=True) for k in range(FRAMES)]


def test_names_and_unknown_segment():
    src = small(seed=7)
    assert src.segment_names() == ["sim-7-0000", "sim-7-0001", "sim-7-0002"]
    with pytest.raises(KeyError, match="sim-7-0000"):
        src.frames("sim-0-0000")
    with pytest.raises(KeyError):
        src.frames("sim-7-0003")


def test_frame_contract(frames, seg):
    prev_t = None
    for f, _truth, _ in frames:
        assert isinstance(f, Frame)
        assert f.range_image.shape == (64, COLS, 4) and f.range_image.dtype == np.float32
        assert f.range_image_pose.shape == (64, COLS, 6)
        assert f.points is None
        assert np.all(f.range_image[..., 3] == 0)
        assert f.world_from_vehicle.shape == (4, 4)
        np.testing.assert_allclose(f.calibration.extrinsic[:3, 3], (1.43, 0.0, 2.184))
        assert set(np.unique(f.boxes.type)) <= {int(t) for t in ObjectType}
        assert len(set(f.boxes.track_id)) == len(f.boxes)
        if prev_t is not None:
            assert f.timestamp_micros - prev_t == 100_000
        prev_t = f.timestamp_micros
        pts = f.points_vehicle()
        assert pts.shape[1] == 4 and len(pts) == int((f.range_image[..., 0] > 0).sum())
    # the per-pixel pose follows the ego while it moves (rolling shutter)
    ego_v = seg.ego.v[seg.warmup_steps : seg.warmup_steps + FRAMES]
    k = int(np.argmax(ego_v))
    if ego_v[k] > 1.0:
        pp = frames[k][0].range_image_pose
        assert np.hypot(*(pp[0, -1, 3:5] - pp[0, 0, 3:5])) > 0.05


def test_same_seed_identical_different_seed_differs(frames):
    again = small().segment("sim-0-0001")
    for k in (0, FRAMES - 1):
        a, b = frames[k][0], again.frame(k)
        assert np.array_equal(a.range_image, b.range_image)
        assert np.array_equal(a.world_from_vehicle, b.world_from_vehicle)
        assert np.array_equal(a.boxes.center, b.boxes.center)
        assert list(a.boxes.track_id) == list(b.boxes.track_id)
    other = small(seed=1).segment("sim-1-0001").frame(0)
    sibling = small().segment("sim-0-0002").frame(0)
    for f in (other, sibling):
        assert not np.array_equal(f.range_image[..., 0], frames[0][0].range_image[..., 0])


def _first_frame(src_bytes, name):
    src = pickle.loads(src_bytes)
    f = next(iter(src.frames(name)))
    return f.range_image, f.boxes.center, f.timestamp_micros


def test_fresh_process_gives_the_same_frames():
    src = small()
    local = next(iter(src.frames("sim-0-0000")))
    ctx = mp.get_context("spawn")
    with ctx.Pool(1) as pool:
        ri, centers, ts = pool.apply(_first_frame, (pickle.dumps(src), "sim-0-0000"))
    assert np.array_equal(ri, local.range_image)
    assert np.array_equal(centers, local.boxes.center)
    assert ts == local.timestamp_micros


def test_points_inside_labelled_boxes_belong_to_that_object(frames):
    checked = 0
    for f, truth, scan in frames:
        pts, pix = range_image_to_points(
            f.range_image,
            f.calibration,
            f.range_image_pose,
            f.world_from_vehicle,
            return_pixels=True,
        )
        hit = scan.hit_obj[pix[:, 0], pix[:, 1]]
        b = f.boxes
        for i in range(len(b)):
            c, s = math.cos(b.heading[i]), math.sin(b.heading[i])
            d = pts[:, :3] - b.center[i]
            lx, ly = c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]
            L, W, H = b.size[i]
            mx, my = min(0.1, L / 4), min(0.1, W / 4)
            inside = (
                (np.abs(lx) < L / 2 - mx)
                & (np.abs(ly) < W / 2 - my)
                & (d[:, 2] > -H / 2 + 0.25)
                & (d[:, 2] < H / 2 - 0.05)
            )
            assert np.all(hit[inside] == truth.obj_index[i]), b.track_id[i]
            checked += int(inside.sum())
            # and the object's own returns lie inside its (slightly enlarged) box
            mine = hit == truth.obj_index[i]
            assert mine.sum() == truth.num_points[i] >= 1
            tol = 0.1
            assert np.all((np.abs(lx[mine]) < L / 2 + tol) & (np.abs(ly[mine]) < W / 2 + tol))
    assert checked > 500


def test_moving_boxes_move_with_their_speed(frames):
    moved = 0
    for (f0, t0, _), (f1, t1, _) in itertools.pairwise(frames):
        idx = {tid: i for i, tid in enumerate(t0.track_id)}
        for j, tid in enumerate(t1.track_id):
            i = idx.get(tid)
            if i is None:
                continue
            # world displacement of the box between the two frames...
            dw = t1.world_center[j, :2] - t0.world_center[i, :2]
            # ...matches the box centres of the frames themselves (vehicle frames + poses)
            cw0 = f0.world_from_vehicle[:3, :3] @ f0.boxes.center[i] + f0.world_from_vehicle[:3, 3]
            cw1 = f1.world_from_vehicle[:3, :3] @ f1.boxes.center[j] + f1.world_from_vehicle[:3, 3]
            np.testing.assert_allclose(cw1[:2] - cw0[:2], dw, atol=1e-6)
            dt = t1.time_s[j] - t0.time_s[i]
            assert 0.09 < dt < 0.11
            v = 0.5 * (t0.speed[i] + t1.speed[j])
            dist = float(np.hypot(*dw))
            # the path is an arc: chord <= arc, and close to it (constant acceleration)
            assert dist <= v * dt + 0.02 + 0.05 * abs(t1.speed[j] - t0.speed[i])
            assert dist >= 0.97 * v * dt - 0.02 - 0.05 * abs(t1.speed[j] - t0.speed[i])
            if v > 1.0:
                moved += 1
                heading = math.atan2(dw[1], dw[0])
                assert abs(wrap_angle(heading - t1.world_heading[j])) < 0.2
    assert moved > 5


def test_labels_within_range_and_counted(frames):
    for f, truth, _ in frames:
        assert np.all(np.hypot(f.boxes.center[:, 0], f.boxes.center[:, 1]) <= 75.0)
        assert np.all(truth.num_points >= 1)


def test_config_errors_name_the_field():
    with pytest.raises(ConfigError, match=r"lidar.columns"):
        SimSource(lidar={"columns": 0})
    with pytest.raises(ConfigError, match=r"agents.vehicle.max_decel"):
        SimSource(agents={"vehicle": {"max_decel": -1}})
    with pytest.raises(ConfigError, match=r"scene: unknown key\(s\) \['lanes'\]"):
        SimSource(scene={"lanes": 3})
    with pytest.raises(ConfigError, match="frames_per_segment"):
        SimSource(frames_per_segment=0)
    with pytest.raises(ConfigError, match=r"scene.lane_width_m"):
        SimSource(scene={"lane_width_m": [3.7, 3.3]})


def test_hydra_config_instantiates():
    from hydra import compose, initialize_config_dir
    from hydra.utils import instantiate

    with initialize_config_dir(str(ROOT / "dpocc" / "conf"), version_base="1.3"):
        cfg = compose("generate", overrides=["source=sim"]).source
    src = instantiate(cfg)
    assert isinstance(src, SimSource)
    assert src.lidar.columns == 2650 and src.frames_per_segment == 200
    assert src.agents.vehicle.max_decel == 6.0
    # source=sim is SimConfig: the same settings as the Python defaults
    default = SimSource()
    for part in ("num_segments", "seed", "frames_per_segment", "scene", "lidar", "agents"):
        assert getattr(src, part) == getattr(default, part), part
    pickle.loads(pickle.dumps(src))
