"""Waymo Open Dataset v2 reader and writer: round trip with the simulator, the v2 columns,
a hand-computed conversion, second returns, other lasers, float32 columns, streaming, the
Hydra config, the command line and shards through the same pipeline."""

from __future__ import annotations

import math
import pickle
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest

from dpocc.sources.frame import Boxes, Frame, LidarCalibration, euler_to_rotation
from dpocc.sources.frame import range_image_to_points as to_points
from dpocc.sources.sim import SimSource
from dpocc.sources.waymo import (
    SegmentReader,
    WaymoSource,
    points_in_box_counts,
    pose_to_euler,
    write_segment_v2,
)
from dpocc.sources.waymo.__main__ import main as cli

REPO = Path(__file__).resolve().parents[2]
# seed 1, segment 0: the ego drives at 8.5-9 m/s over these frames, so every column of a
# spin has its own pose (about 0.9 m between the first and the last column).
SIM = {"num_segments": 1, "seed": 1, "frames_per_segment": 12, "lidar": {"columns": 384}}
NAME = "sim-1-0000"
COMPONENTS = ("lidar", "lidar_calibration", "lidar_pose", "lidar_box", "vehicle_pose")


@pytest.fixture(scope="module")
def sim_frames():
    return list(SimSource(**SIM).frames(NAME))


@pytest.fixture(scope="module")
def sim_root(tmp_path_factory, sim_frames):
    root = tmp_path_factory.mktemp("waymo_sim")
    write_segment_v2(sim_frames, root, "training", NAME)
    return root


def copy_root(root: Path, tmp_path: Path) -> Path:
    out = tmp_path / "root"
    shutil.copytree(root, out)
    return out


def comp(root: Path, component: str, name: str = NAME) -> Path:
    return root / "training" / component / f"{name}.parquet"


def assert_same_frames(a: Frame, b: Frame) -> None:
    assert b.timestamp_micros == a.timestamp_micros
    np.testing.assert_array_equal(b.world_from_vehicle, a.world_from_vehicle)
    np.testing.assert_array_equal(b.range_image, a.range_image)
    np.testing.assert_array_equal(b.range_image_pose, a.range_image_pose)
    np.testing.assert_array_equal(b.calibration.extrinsic, a.calibration.extrinsic)
    np.testing.assert_array_equal(b.calibration.beam_inclinations, a.calibration.beam_inclinations)
    for field in ("center", "size", "heading", "type", "track_id"):
        np.testing.assert_array_equal(getattr(b.boxes, field), getattr(a.boxes, field))


# ----------------------------------------------------------------------------- round trip
def test_round_trip_gives_the_simulator_points_boxes_poses(sim_frames, sim_root):
    src = WaymoSource(sim_root)
    assert src.segment_names() == [NAME]
    back = list(src.frames(NAME))
    assert len(back) == len(sim_frames) == 12
    assert np.all(np.diff([f.timestamp_micros for f in back]) == 100_000)
    for a, b in zip(sim_frames, back, strict=True):
        assert b.segment == NAME and b.points is None
        assert b.range_image.dtype == np.float32 and b.range_image.shape == (64, 384, 4)
        assert b.range_image_pose.dtype == np.float32 and b.range_image_pose.shape == (64, 384, 6)
        assert_same_frames(a, b)
        assert len(b.boxes) > 10
        pts_sim, pts_read = a.points_vehicle(), b.points_vehicle()
        assert pts_read.shape == pts_sim.shape and len(pts_read) > 5000
        assert np.abs(pts_read[:, :3] - pts_sim[:, :3]).max() < 1e-3  # within 1 mm
        np.testing.assert_array_equal(pts_read[:, 3], pts_sim[:, 3])
        # The ego moves during the spin: the per-pixel pose is not constant and matters.
        travel = np.hypot(*(b.range_image_pose[0, -1, 3:5] - b.range_image_pose[0, 0, 3:5]))
        assert travel > 0.5
        no_pose = to_points(b.range_image, b.calibration)
        assert np.linalg.norm(no_pose[:, :3] - pts_read[:, :3], axis=1).max() > 0.3


def test_written_columns_follow_the_v2_layout(sim_frames, sim_root):
    f64, f32, i64, i8, s = pa.float64(), pa.float32(), pa.int64(), pa.int8(), pa.string()
    img = {"values": pa.list_(f32), "shape": pa.list_(pa.int32(), 3)}
    transform = pa.list_(f64, 16)
    keys = {"key.segment_context_name": s, "key.frame_timestamp_micros": i64}
    expected = {
        "lidar": {
            **keys,
            "key.laser_name": i8,
            **{
                f"[LiDARComponent].range_image_return{r}.{k}": t
                for r in (1, 2)
                for k, t in img.items()
            },
        },
        "lidar_pose": {
            **keys,
            "key.laser_name": i8,
            **{f"[LiDARPoseComponent].range_image_return1.{k}": t for k, t in img.items()},
        },
        "lidar_calibration": {
            "key.segment_context_name": s,
            "key.laser_name": i8,
            "[LiDARCalibrationComponent].extrinsic.transform": transform,
            "[LiDARCalibrationComponent].beam_inclination.min": f64,
            "[LiDARCalibrationComponent].beam_inclination.max": f64,
            "[LiDARCalibrationComponent].beam_inclination.values": pa.list_(f64),
        },
        "lidar_box": {
            **keys,
            "key.laser_object_id": s,
            **{f"[LiDARBoxComponent].box.{p}.{a}": f64 for p in ("center", "size") for a in "xyz"},
            "[LiDARBoxComponent].box.heading": f64,
            "[LiDARBoxComponent].type": i8,
            "[LiDARBoxComponent].num_lidar_points_in_box": i64,
            "[LiDARBoxComponent].num_top_lidar_points_in_box": i64,
        },
        "vehicle_pose": {**keys, "[VehiclePoseComponent].world_from_vehicle.transform": transform},
    }
    for component, columns in expected.items():
        schema = pq.read_schema(comp(sim_root, component))
        for name, t in columns.items():
            got = schema.field(name).type
            if pa.types.is_list(t) or pa.types.is_fixed_size_list(t):
                assert type(got) is type(t) and got.value_type == t.value_type, (name, got)
                if pa.types.is_fixed_size_list(t):
                    assert got.list_size == t.list_size
            else:
                assert got == t, (component, name, got)

    lidar = pq.read_table(comp(sim_root, "lidar"))
    assert lidar.num_rows == 12 and set(lidar["key.laser_name"].to_pylist()) == {1}
    assert set(lidar["key.segment_context_name"].to_pylist()) == {NAME}
    row0 = lidar.slice(0, 1)
    assert row0["[LiDARComponent].range_image_return1.shape"].to_pylist() == [[64, 384, 4]]
    flat = np.asarray(row0["[LiDARComponent].range_image_return1.values"][0].values)
    np.testing.assert_array_equal(flat, sim_frames[0].range_image.ravel())  # row-major H, W, C
    second = np.asarray(row0["[LiDARComponent].range_image_return2.values"][0].values)
    assert np.all(second.reshape(64, 384, 4)[..., 0] == -1)  # the simulator has no 2nd return
    pose = pq.read_table(comp(sim_root, "lidar_pose")).slice(3, 1)
    flat = np.asarray(pose["[LiDARPoseComponent].range_image_return1.values"][0].values)
    np.testing.assert_array_equal(flat.reshape(64, 384, 6), sim_frames[3].range_image_pose)

    vp = pq.read_table(comp(sim_root, "vehicle_pose"))
    for k in (0, 11):
        t = np.asarray(vp["[VehiclePoseComponent].world_from_vehicle.transform"][k].values)
        wfv = sim_frames[k].world_from_vehicle
        assert (t[3], t[7], t[11]) == tuple(wfv[:3, 3])  # translation: row-major
        np.testing.assert_array_equal(t.reshape(4, 4), wfv)

    cal = pq.read_table(comp(sim_root, "lidar_calibration")).to_pylist()
    assert len(cal) == 1 and cal[0]["key.laser_name"] == 1
    inc = np.asarray(cal[0]["[LiDARCalibrationComponent].beam_inclination.values"])
    assert len(inc) == 64 and np.all(np.diff(inc) > 0)
    assert cal[0]["[LiDARCalibrationComponent].beam_inclination.min"] == inc[0]
    ext = np.asarray(cal[0]["[LiDARCalibrationComponent].extrinsic.transform"]).reshape(4, 4)
    np.testing.assert_allclose(ext[:3, 3], (1.43, 0.0, 2.184))
    assert math.degrees(math.atan2(ext[1, 0], ext[0, 0])) == pytest.approx(148.0)

    boxes = pq.read_table(comp(sim_root, "lidar_box"))
    assert boxes.num_rows == sum(len(f.boxes) for f in sim_frames)
    assert boxes["[LiDARBoxComponent].speed.x"].null_count == boxes.num_rows
    counts = np.asarray(boxes["[LiDARBoxComponent].num_lidar_points_in_box"])
    assert (counts > 0).mean() > 0.9  # labelled objects are hit by the LiDAR


def test_points_in_box_counts_agree_with_a_brute_force_count(sim_frames):
    f = sim_frames[4]
    pts = f.points_vehicle()[:, :3].astype(np.float64)
    counts = points_in_box_counts(pts, f.boxes)
    for i in range(len(f.boxes)):
        h = f.boxes.heading[i]
        rot = np.array([[math.cos(h), -math.sin(h), 0], [math.sin(h), math.cos(h), 0], [0, 0, 1]])
        local = (pts - f.boxes.center[i]) @ rot  # rows: rot.T @ (p - c)
        inside = np.all(np.abs(local) <= f.boxes.size[i] / 2, axis=1)
        assert counts[i] == inside.sum()
    assert counts.sum() > 100


def test_pose_to_euler_inverts_euler_to_rotation():
    rng = np.random.default_rng(3)
    for _ in range(20):
        roll, yaw = rng.uniform(-math.pi, math.pi, 2)
        pitch = rng.uniform(-1.5, 1.5)
        m = np.eye(4)
        m[:3, :3] = euler_to_rotation(np.float64(roll), np.float64(pitch), np.float64(yaw))
        m[:3, 3] = rng.normal(size=3) * 100
        np.testing.assert_allclose(pose_to_euler(m), [roll, pitch, yaw, *m[:3, 3]], atol=1e-9)


# ------------------------------------------------------------------ hand-built v2 files
def write_hand_segment(root: Path, name: str, columns: dict[str, dict]) -> None:
    for component, cols in columns.items():
        path = root / "training" / component / f"{name}.parquet"
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.table(cols), path)


def test_hand_computed_points_uniform_inclinations_and_pixel_pose(tmp_path):
    # A 2 x 4 image; no per-beam inclinations, so rows spread uniformly over [-0.2, 0.2]:
    # lowest beam k=0 at -0.1, k=1 at +0.1; reversed, row 0 is +0.1 and row 1 is -0.1.
    # Column c of 4 looks at ((4 - c - 0.5) / 4 * 2 - 1) * pi (extrinsic yaw 0):
    # c=1 -> pi/4, c=2 -> -pi/4. Sensor at (1, 0, 2) in the vehicle frame.
    name, ts = "hand-segment", 1_000_000
    image = np.zeros((2, 4, 4), np.float32)
    image[..., 0] = -1.0
    image[1, 1] = (10.0, 0.5, 0.0, 0.0)
    image[0, 2] = (5.0, 0.25, 0.0, 0.0)
    frame_pose = np.eye(4)
    frame_pose[:3, 3] = (100.0, 50.0, 0.0)
    pixel_pose = np.tile(np.array([0, 0, 0, 100, 50, 0], np.float32), (2, 4, 1))
    pixel_pose[1, 1] = (0.0, 0.0, math.pi / 2, 100.5, 50.0, 0.0)  # yawed 90 deg, 0.5 m ahead
    extrinsic = np.eye(4)
    extrinsic[:3, 3] = (1.0, 0.0, 2.0)
    keys = {
        "key.segment_context_name": pa.array([name]),
        "key.frame_timestamp_micros": pa.array([ts], pa.int64()),
        "key.laser_name": pa.array([1], pa.int8()),
    }
    shape_type = pa.list_(pa.int32())  # variable-size lists are accepted too
    box_cols = {
        f"[LiDARBoxComponent].box.{p}.{a}": pa.array([], pa.float64())
        for p in ("center", "size")
        for a in "xyz"
    }
    write_hand_segment(
        tmp_path,
        name,
        {
            "lidar": {
                **keys,
                "[LiDARComponent].range_image_return1.values": pa.array(
                    [image.ravel()], pa.list_(pa.float32())
                ),
                "[LiDARComponent].range_image_return1.shape": pa.array([[2, 4, 4]], shape_type),
            },
            "lidar_pose": {
                **keys,
                "[LiDARPoseComponent].range_image_return1.values": pa.array(
                    [pixel_pose.ravel()], pa.list_(pa.float32())
                ),
                "[LiDARPoseComponent].range_image_return1.shape": pa.array([[2, 4, 6]], shape_type),
            },
            "lidar_calibration": {
                "key.segment_context_name": pa.array([name]),
                "key.laser_name": pa.array([1], pa.int8()),
                "[LiDARCalibrationComponent].extrinsic.transform": pa.array(
                    [extrinsic.ravel()], pa.list_(pa.float64(), 16)
                ),
                "[LiDARCalibrationComponent].beam_inclination.min": pa.array([-0.2]),
                "[LiDARCalibrationComponent].beam_inclination.max": pa.array([0.2]),
                "[LiDARCalibrationComponent].beam_inclination.values": pa.array(
                    [None], pa.list_(pa.float64())
                ),
            },
            "lidar_box": {
                "key.segment_context_name": pa.array([], pa.string()),
                "key.frame_timestamp_micros": pa.array([], pa.int64()),
                "key.laser_object_id": pa.array([], pa.string()),
                **box_cols,
                "[LiDARBoxComponent].box.heading": pa.array([], pa.float64()),
                "[LiDARBoxComponent].type": pa.array([], pa.int8()),
            },
            "vehicle_pose": {
                "key.segment_context_name": pa.array([name]),
                "key.frame_timestamp_micros": pa.array([ts], pa.int64()),
                "[VehiclePoseComponent].world_from_vehicle.transform": pa.array(
                    [frame_pose.ravel()], pa.list_(pa.float64(), 16)
                ),
            },
        },
    )
    (frame,) = list(WaymoSource(tmp_path).frames(name))
    np.testing.assert_allclose(frame.calibration.beam_inclinations, [-0.1, 0.1])
    assert len(frame.boxes) == 0
    pts = frame.points_vehicle()
    assert pts.shape == (2, 4)
    c, s = math.cos(0.1), math.sin(0.1)
    r2 = math.sqrt(0.5)
    # pixel (0, 2): inclination +0.1, azimuth -pi/4, the frame's own pose
    p02 = np.array([5 * r2 * c + 1.0, -5 * r2 * c, 5 * s + 2.0])
    # pixel (1, 1): inclination -0.1, azimuth +pi/4, then Rz(90 deg) and 0.5 m forward
    v = np.array([10 * r2 * c + 1.0, 10 * r2 * c, -10 * s + 2.0])
    p11 = np.array([-v[1] + 0.5, v[0], v[2]])
    np.testing.assert_allclose(pts[0, :3], p02, atol=1e-5)  # row-major pixel order
    np.testing.assert_allclose(pts[1, :3], p11, atol=1e-5)
    np.testing.assert_allclose(pts[:, 3], [0.25, 0.5])


# ---------------------------------------------------------------- variations of the files
def test_second_return(sim_root, sim_frames, tmp_path):
    root = copy_root(sim_root, tmp_path)
    path = comp(root, "lidar")
    table = pq.read_table(path)
    col1 = "[LiDARComponent].range_image_return1.values"
    seconds = []
    for k in range(table.num_rows):
        img = np.asarray(table[col1][k].values).reshape(64, 384, 4).copy()
        far = img[..., 0] > 0
        img[..., 0] = np.where(far & (np.arange(384)[None, :] % 3 == 0), img[..., 0] + 1.5, -1.0)
        seconds.append(img)
    values = pa.array([s.ravel() for s in seconds], pa.list_(pa.float32()))
    col2 = "[LiDARComponent].range_image_return2.values"
    table = table.set_column(table.schema.get_field_index(col2), col2, values)
    pq.write_table(table, path)
    second = list(WaymoSource(root, return_index=2).frames(NAME))
    first = list(WaymoSource(root).frames(NAME))
    for k, (a, b) in enumerate(zip(first, second, strict=True)):
        np.testing.assert_array_equal(a.range_image, sim_frames[k].range_image)
        np.testing.assert_array_equal(b.range_image, seconds[k])
        np.testing.assert_array_equal(b.range_image_pose, a.range_image_pose)  # return 1 pose
        expect = to_points(seconds[k], a.calibration, a.range_image_pose, a.world_from_vehicle)
        np.testing.assert_array_equal(b.points_vehicle(), expect)


def test_only_top_rows_are_read_in_time_order_from_shuffled_row_groups(
    sim_root, sim_frames, tmp_path
):
    root = copy_root(sim_root, tmp_path)
    rng = np.random.default_rng(0)
    lidar = pq.read_table(comp(root, "lidar"))
    stamps = lidar["key.frame_timestamp_micros"].to_pylist()
    # FRONT (2) and SIDE_LEFT (3) lasers: 8 x 16 range images at every frame
    side = []
    for laser in (2, 3):
        vals = [rng.uniform(1, 20, 8 * 16 * 4).astype(np.float32) for _ in stamps]
        side.append(
            pa.table(
                {
                    "key.segment_context_name": [NAME] * len(stamps),
                    "key.frame_timestamp_micros": pa.array(stamps, pa.int64()),
                    "key.laser_name": pa.array([laser] * len(stamps), pa.int8()),
                    **{
                        f"[LiDARComponent].range_image_return{r}.values": pa.array(
                            vals, pa.list_(pa.float32())
                        )
                        for r in (1, 2)
                    },
                    **{
                        f"[LiDARComponent].range_image_return{r}.shape": pa.array(
                            [[8, 16, 4]] * len(stamps), pa.list_(pa.int32(), 3)
                        )
                        for r in (1, 2)
                    },
                },
                schema=lidar.schema,
            )
        )
    mixed = pa.concat_tables([lidar, *side])
    mixed = mixed.take(pa.array(rng.permutation(mixed.num_rows)))
    pq.write_table(mixed, comp(root, "lidar"), row_group_size=5)  # rows out of time order
    pose = pq.read_table(comp(root, "lidar_pose"))
    pose = pose.take(pa.array(rng.permutation(pose.num_rows)))
    pq.write_table(pose, comp(root, "lidar_pose"), row_group_size=4)
    cal = pq.read_table(comp(root, "lidar_calibration"))
    other = cal.set_column(1, "key.laser_name", pa.array([2], pa.int8()))
    pq.write_table(pa.concat_tables([other, cal]), comp(root, "lidar_calibration"))
    src = WaymoSource(root)
    assert src.segment_info(NAME)["lidar_laser_names"] == [1, 2, 3]
    reader = src.reader(NAME)
    back = list(reader.frames())
    assert len(back) == 12
    for a, b in zip(sim_frames, back, strict=True):
        assert_same_frames(a, b)
    # Rows passed over on the way to an earlier frame were kept, not read again (lidar rows
    # after the last TOP row of their row group are never decoded).
    assert reader.rows_decoded["lidar"] <= 12 * 3 and reader.rows_decoded["lidar_pose"] == 12
    # Without a cache, out-of-order rows restart their row group: slower, same frames.
    tight = SegmentReader(reader.paths, NAME, cache_bytes=0)
    for a, b in zip(sim_frames, tight.frames(), strict=True):
        assert_same_frames(a, b)
    assert tight.rows_decoded["lidar_pose"] > 12


def test_float32_columns_declared_float64_are_cast_on_read(sim_root, sim_frames, tmp_path):
    root = copy_root(sim_root, tmp_path)

    def cast(component, names):
        table = pq.read_table(comp(root, component))
        for n in names:
            t = table.schema.field(n).type
            new = pa.list_(pa.float32(), t.list_size) if pa.types.is_fixed_size_list(t) else None
            col = pc.cast(table[n], new or pa.float32())
            table = table.set_column(table.schema.get_field_index(n), n, col)
        pq.write_table(table, comp(root, component))

    box = "[LiDARBoxComponent].box"
    cast("vehicle_pose", ["[VehiclePoseComponent].world_from_vehicle.transform"])
    cast("lidar_box", [f"{box}.{p}.{a}" for p in ("center", "size") for a in "xyz"])
    cast("lidar_box", [f"{box}.heading"])
    cast("lidar_calibration", ["[LiDARCalibrationComponent].extrinsic.transform"])
    cal = "[LiDARCalibrationComponent].beam_inclination"
    cast("lidar_calibration", [f"{cal}.min", f"{cal}.max"])
    assert pq.read_schema(comp(root, "lidar_box")).field(f"{box}.center.x").type == pa.float32()
    back = list(WaymoSource(root).frames(NAME))

    def f32(x):
        return np.asarray(x, np.float32).astype(np.float64)

    for a, b in zip(sim_frames, back, strict=True):
        assert b.world_from_vehicle.dtype == np.float64
        np.testing.assert_array_equal(b.world_from_vehicle, f32(a.world_from_vehicle))
        np.testing.assert_array_equal(b.boxes.center, f32(a.boxes.center))
        np.testing.assert_array_equal(b.boxes.heading, f32(a.boxes.heading))
        np.testing.assert_array_equal(b.calibration.extrinsic, f32(a.calibration.extrinsic))
        np.testing.assert_array_equal(b.range_image, a.range_image)


# --------------------------------------------------------------------------- streaming
def synthetic_frames(n: int, beams: int, columns: int, name: str, pose: bool = True):
    rng = np.random.default_rng(7)
    ext = np.eye(4)
    ext[:3, 3] = (1.43, 0.0, 2.184)
    cal = LidarCalibration(ext, np.linspace(-0.3, 0.04, beams))
    for k in range(n):
        image = np.zeros((beams, columns, 4), np.float32)
        image[..., 0] = rng.uniform(2.0, 60.0, (beams, columns))
        image[..., 1] = rng.uniform(0.0, 1.0, (beams, columns))
        wfv = np.eye(4)
        wfv[:3, 3] = (500.0 + 1.0 * k, -300.0, 12.0)
        pixel = None
        if pose:
            pixel = np.zeros((beams, columns, 6), np.float32)
            pixel[..., 3] = wfv[0, 3] + np.linspace(-0.05, 0.05, columns)[None, :]
            pixel[..., 4:6] = wfv[1:3, 3]
        boxes = Boxes([[10.0, 0.0, 1.0]], [[4.0, 2.0, 1.6]], [0.3], [1], ["veh-1"])
        yield Frame(name, 10**9 + 100_000 * k, wfv, cal, boxes, image, pixel)


PEAK_SCRIPT = """
import sys
import pyarrow as pa
import pyarrow.parquet as pq
from dpocc.sources.waymo import WaymoSource
root = sys.argv[1]
n = 0
for frame in WaymoSource(root).frames("long"):
    n += frame.range_image.shape[0] > 0
streamed = pa.default_memory_pool().max_memory()
column = "[LiDARPoseComponent].range_image_return1.values"
pq.read_table(f"{root}/training/lidar_pose/long.parquet", columns=[column])
print(n, streamed, pa.default_memory_pool().max_memory())
"""


def test_a_segment_is_read_one_frame_at_a_time(tmp_path):
    n, beams, columns = 40, 64, 512
    write_segment_v2(synthetic_frames(n, beams, columns, "long"), tmp_path, "training", "long")
    per_frame = beams * columns * (4 + 6) * 4  # float32 range image + per-pixel pose
    # Arrow's peak memory in a fresh process: reading every frame, then (for comparison) the
    # pose column of the whole segment at once.
    result = subprocess.run(
        [sys.executable, "-c", PEAK_SCRIPT, str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    frames, streamed, whole = (int(v) for v in result.stdout.split())
    assert frames == n
    assert whole > 0.9 * n * beams * columns * 6 * 4  # the measure sees a whole column
    assert streamed < n * per_frame / 8, (streamed, per_frame)  # a few frames at most


def test_one_row_group_in_reverse_time_order_is_decoded_once(tmp_path):
    frames = list(synthetic_frames(10, 16, 64, "rev"))
    write_segment_v2(frames, tmp_path, "training", "rev")
    for component in ("lidar", "lidar_pose"):
        path = tmp_path / "training" / component / "rev.parquet"
        table = pq.read_table(path)
        pq.write_table(table.take(pa.array(np.arange(10)[::-1])), path, row_group_size=100)
        assert pq.ParquetFile(path).num_row_groups == 1
    reader = WaymoSource(tmp_path).reader("rev")
    back = list(reader.frames())
    for a, b in zip(frames, back, strict=True):
        np.testing.assert_array_equal(a.range_image, b.range_image)
        np.testing.assert_array_equal(a.range_image_pose, b.range_image_pose)
    assert reader.rows_decoded == {"lidar": 10, "lidar_pose": 10}


def test_frames_without_pixel_poses_get_the_frame_pose(tmp_path):
    frames = list(synthetic_frames(3, 8, 32, "still", pose=False))
    write_segment_v2(frames, tmp_path, "training", "still")
    back = list(WaymoSource(tmp_path).frames("still"))
    for a, b in zip(frames, back, strict=True):
        pose = b.range_image_pose
        assert pose.shape == (8, 32, 6) and np.all(pose == pose[0, 0])
        d = np.abs(a.points_vehicle()[:, :3] - b.points_vehicle()[:, :3]).max()
        assert d < 1e-3  # float32 world positions near 500 m


# ------------------------------------------------------------- contract, config, command
def test_source_is_picklable_and_lists_segments(sim_root, sim_frames):
    src = WaymoSource(str(sim_root), split="training", segments=[NAME])
    again = pickle.loads(pickle.dumps(src))
    assert again.segment_names() == [NAME] and again.root == src.root
    assert "segments=1 listed" in repr(again)
    first = next(again.frames(NAME))
    assert_same_frames(sim_frames[0], first)
    info = again.segment_info(NAME)
    assert info["frames"] == 12 and info["range_image_shape"] == [64, 384, 4]
    assert info["box_rows"] == sum(len(f.boxes) for f in sim_frames)


def test_hydra_config_instantiates_the_source(sim_root):
    from hydra import compose, initialize_config_dir
    from hydra.utils import instantiate
    from omegaconf.errors import MissingMandatoryValue

    with initialize_config_dir(str(REPO / "dpocc" / "conf"), version_base="1.3"):
        cfg = compose("generate", overrides=["source=waymo"])
        given = compose("generate", overrides=["source=waymo", f"source.root={sim_root}"])
        listed = compose(
            "generate",
            overrides=["source=waymo", f"source.root={sim_root}", f"source.segments=[{NAME}]"],
        )
    assert cfg.source.split == "training" and cfg.source.return_index == 1
    assert cfg.source.segments is None
    with pytest.raises(MissingMandatoryValue, match="root"):
        instantiate(cfg.source)
    src = instantiate(given.source, _convert_="all")
    assert isinstance(src, WaymoSource) and src.segment_names() == [NAME]
    assert instantiate(listed.source).segment_names() == [NAME]  # ListConfig accepted


@pytest.mark.slow
def test_export_command_writes_simulated_segments(tmp_path, capsys):
    out = tmp_path / "export"
    args = ["--seed", "2", "--segments", "2", "--frames", "3", "--columns", "96", "--beams", "16"]
    assert cli(["export", *args, "--out", str(out)]) == 0
    assert "wrote 2 segment(s)" in capsys.readouterr().out
    names = ["sim-2-0000", "sim-2-0001"]
    for c in COMPONENTS:
        assert sorted(p.name for p in (out / "training" / c).iterdir()) == [
            f"{n}.parquet" for n in names
        ]
    src = WaymoSource(out)
    assert src.segment_names() == names
    sim = SimSource(
        num_segments=2, seed=2, frames_per_segment=3, lidar={"columns": 96, "beams": 16}
    )
    for a, b in zip(sim.frames(names[1]), src.frames(names[1]), strict=True):
        assert_same_frames(a, b)
    result = subprocess.run(
        [sys.executable, "-m", "dpocc.sources.waymo", "info", "--root", str(out)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    assert "2 segment(s)" in result.stdout
    assert "sim-2-0001: 3 frames over 0.2 s, TOP range image [16, 96, 4]" in result.stdout
    assert cli(["info", "--root", str(tmp_path / "nothing")]) == 2
    assert "is not a directory" in capsys.readouterr().err


# ------------------------------------------------------------------- shards, same pipeline
def test_shards_from_the_v2_files_equal_shards_from_the_simulator(sim_root, tmp_path):
    from hydra import compose, initialize_config_dir

    from dpocc.generate import generate
    from dpocc.shards import load_manifest, read_segment_record

    common = ["grid=tiny", "progress=false", "dataset.sequence_length=5"]
    sim = [
        "source=sim",
        "source.num_segments=1",
        "source.seed=1",
        "source.frames_per_segment=12",
        "source.lidar.columns=384",
    ]
    with initialize_config_dir(str(REPO / "dpocc" / "conf"), version_base="1.3"):
        sim_cfg = compose("generate", overrides=[*sim, f"out_dir={tmp_path / 'sim'}", *common])
        waymo_cfg = compose(
            "generate",
            overrides=[
                "source=waymo",
                f"source.root={sim_root}",
                f"out_dir={tmp_path / 'waymo'}",
                *common,
            ],
        )
    a = generate(sim_cfg)
    b = generate(waymo_cfg)
    assert a["frames"] == b["frames"] == 12 and a["windows"] == b["windows"]
    ma, mb = load_manifest(tmp_path / "sim"), load_manifest(tmp_path / "waymo")
    assert mb["settings"]["source"]["_target_"] == "dpocc.sources.waymo.WaymoSource"
    assert ma["stats"] == mb["stats"]
    assert ma["segment_order"] == mb["segment_order"] == [NAME]
    assert ma["segments"][NAME]["mask_cells"] == mb["segments"][NAME]["mask_cells"]
    rec_a = read_segment_record(tmp_path / "sim", NAME)
    rec_b = read_segment_record(tmp_path / "waymo", NAME)
    assert rec_a["timestamps"] == rec_b["timestamps"]
    for array in ("masses", "mask"):
        x = np.load(tmp_path / "sim" / rec_a["dir"] / f"{array}.npy")
        y = np.load(tmp_path / "waymo" / rec_b["dir"] / f"{array}.npy")
        assert x.shape[0] == 12
        np.testing.assert_array_equal(x, y)
    # Not a trivial comparison: a street with free and occupied cells and moving objects.
    masses = np.load(tmp_path / "waymo" / rec_b["dir"] / "masses.npy").astype(np.float32)
    assert (masses[:, 1] > 0.5).mean() > 0.2 and (masses[:, 0] > 0.5).any()
    assert sum(mb["segments"][NAME]["mask_cells"]) > 0


@pytest.mark.slow
def test_worker_processes_read_the_files_too(sim_root, tmp_path):
    from dpocc.eogm import EogmConfig, GridSpec
    from dpocc.generate import generate_dataset

    src = WaymoSource(sim_root)
    kw = {"grid": GridSpec(32, 32, 1 / 3), "eogm": EogmConfig(), "dataset": {"sequence_length": 5}}
    generate_dataset(src, tmp_path / "inline", **kw)
    generate_dataset(src, tmp_path / "spawned", workers=1, **kw)
    for array in ("masses", "mask"):
        a = np.load(tmp_path / "inline" / "segments" / NAME / f"{array}.npy")
        b = np.load(tmp_path / "spawned" / "segments" / NAME / f"{array}.npy")
        np.testing.assert_array_equal(a, b)
