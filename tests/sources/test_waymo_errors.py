"""Malformed Waymo v2 input: each problem raises WaymoFormatError naming the file and what is
wrong; bad arguments name the field and the value."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest

from dpocc.sources.frame import Boxes, Frame, LidarCalibration
from dpocc.sources.waymo import WaymoFormatError, WaymoSource, write_segment_v2

NAME = "seg-a"
COMPONENTS = ("lidar", "lidar_calibration", "lidar_pose", "lidar_box", "vehicle_pose")
T0 = 1_500_000_000_000_000


def small_frames(n: int = 4, beams: int = 8, columns: int = 32):
    rng = np.random.default_rng(1)
    ext = np.eye(4)
    ext[:3, 3] = (1.43, 0.0, 2.184)
    cal = LidarCalibration(ext, np.linspace(-0.3, 0.04, beams))
    for k in range(n):
        image = np.zeros((beams, columns, 4), np.float32)
        image[..., 0] = rng.uniform(2.0, 40.0, (beams, columns))
        wfv = np.eye(4)
        wfv[0, 3] = 0.8 * k
        pose = np.zeros((beams, columns, 6), np.float32)
        pose[..., 3] = wfv[0, 3] + np.linspace(-0.04, 0.04, columns)[None, :]
        boxes = Boxes(
            [[8.0, 1.0, 0.8], [-5.0, 3.0, 0.9]],
            [[4.5, 1.9, 1.6], [0.6, 0.6, 1.8]],
            [0.1, -2.0],
            [1, 2],
            ["veh-1", "ped-2"],
        )
        yield Frame(NAME, T0 + 100_000 * k, wfv, cal, boxes, image, pose)


@pytest.fixture(scope="module")
def good_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("good")
    write_segment_v2(small_frames(), root, "training", NAME)
    return root


@pytest.fixture
def root(good_root, tmp_path):
    out = tmp_path / "root"
    shutil.copytree(good_root, out)
    return out


def path_of(root: Path, component: str) -> Path:
    return root / "training" / component / f"{NAME}.parquet"


def rewrite(root: Path, component: str, fn) -> Path:
    path = path_of(root, component)
    pq.write_table(fn(pq.read_table(path)), path)
    return path


def replace(table: pa.Table, name: str, values) -> pa.Table:
    return table.set_column(table.schema.get_field_index(name), name, values)


def raises(match_parts, fn):
    with pytest.raises(WaymoFormatError) as info:
        fn()
    msg = str(info.value)
    for part in match_parts:
        assert str(part) in msg, f"{part!r} not in {msg!r}"
    return msg


def read_all(root: Path):
    src = WaymoSource(root)
    return [list(src.frames(n)) for n in src.segment_names()]


def test_the_good_segment_reads(good_root):
    (frames,) = read_all(good_root)
    assert len(frames) == 4 and [len(f.boxes) for f in frames] == [2, 2, 2, 2]


@pytest.mark.parametrize("component", COMPONENTS)
def test_missing_component_file(root, component):
    path = path_of(root, component)
    path.unlink()
    if component == "lidar":  # the lidar files define the segments
        raises([path.parent, "no segments"], lambda: WaymoSource(root).segment_names())
        raises([path, "missing component file"], lambda: WaymoSource(root).frames(NAME))
        return
    raises([path, "missing component file", component], lambda: WaymoSource(root).segment_names())
    raises([path, "missing component file"], lambda: WaymoSource(root).frames(NAME))


def test_vehicle_pose_missing_a_frame(root):
    path = rewrite(root, "vehicle_pose", lambda t: t.slice(0, 3))
    lidar = path_of(root, "lidar")
    raises(
        [path, lidar, "frame timestamps disagree", "1 frame(s) only in lidar", T0 + 300_000],
        lambda: read_all(root),
    )


def test_lidar_pose_with_other_timestamps(root):
    def shift(t):
        ts = pc.add(t["key.frame_timestamp_micros"], pa.scalar(50, pa.int64()))
        return replace(t, "key.frame_timestamp_micros", ts)

    path = rewrite(root, "lidar_pose", shift)
    raises(
        [path, "frame timestamps disagree", "only in lidar_pose", T0 + 50], lambda: read_all(root)
    )


def test_boxes_of_an_unknown_frame(root):
    def move(t):
        ts = t["key.frame_timestamp_micros"].to_numpy().copy()
        ts[-1] = T0 + 900_000
        return replace(t, "key.frame_timestamp_micros", pa.array(ts, pa.int64()))

    path = rewrite(root, "lidar_box", move)
    raises([path, "no TOP frame", T0 + 900_000], lambda: read_all(root))


def test_repeated_frame_timestamp(root):
    path = rewrite(root, "vehicle_pose", lambda t: pa.concat_tables([t, t.slice(1, 1)]))
    raises([path, "repeat frame timestamp", T0 + 100_000], lambda: read_all(root))


@pytest.mark.parametrize(
    ("component", "column"),
    [
        ("lidar_box", "[LiDARBoxComponent].box.heading"),
        ("lidar_box", "key.laser_object_id"),
        ("lidar", "[LiDARComponent].range_image_return1.values"),
        ("lidar_pose", "[LiDARPoseComponent].range_image_return1.shape"),
        ("lidar_calibration", "[LiDARCalibrationComponent].extrinsic.transform"),
        ("vehicle_pose", "[VehiclePoseComponent].world_from_vehicle.transform"),
    ],
)
def test_missing_column(root, component, column):
    path = rewrite(root, component, lambda t: t.drop_columns([column]))
    raises([path, "missing column", column], lambda: read_all(root))


def test_missing_second_return_column_only_matters_for_return_2(root):
    col = "[LiDARComponent].range_image_return2.values"
    path = rewrite(root, "lidar", lambda t: t.drop_columns([col]))
    assert len(read_all(root)[0]) == 4
    src = WaymoSource(root, return_index=2)
    raises([path, "missing column", col], lambda: src.frames(NAME))


@pytest.mark.parametrize(
    ("component", "column", "values", "expected"),
    [
        ("lidar_box", "[LiDARBoxComponent].box.center.x", "string", "a float"),
        ("lidar_box", "[LiDARBoxComponent].type", "float", "an integer"),
        ("vehicle_pose", "[VehiclePoseComponent].world_from_vehicle.transform", "strings", "list"),
        ("lidar", "key.frame_timestamp_micros", "float", "an integer"),
        ("lidar", "[LiDARComponent].range_image_return1.values", "string", "a list of floats"),
    ],
)
def test_column_of_unexpected_type(root, component, column, values, expected):
    def retype(t):
        col = t[column]
        if values == "string":
            new = pa.array([str(v) for v in col.to_pylist()], pa.string())
        elif values == "float":
            new = pc.cast(col, pa.float64())
        else:
            new = pa.array([[str(x) for x in v] for v in col.to_pylist()], pa.list_(pa.string()))
        return replace(t, column, new)

    path = rewrite(root, component, retype)
    msg = raises([path, column, "has type", expected], lambda: read_all(root))
    assert re.search(r"has type (string|double|list<.*string>)", msg)


def test_float32_where_float64_is_declared_is_accepted(root):
    col = "[LiDARBoxComponent].box.size.y"
    rewrite(root, "lidar_box", lambda t: replace(t, col, pc.cast(t[col], pa.float32())))
    (frames,) = read_all(root)
    assert frames[0].boxes.size.dtype == np.float64
    np.testing.assert_allclose(frames[0].boxes.size[:, 1], [1.9, 0.6], rtol=1e-7)


def test_root_without_segments(tmp_path):
    missing = tmp_path / "nope"
    raises([missing, "not a directory"], lambda: WaymoSource(missing).segment_names())
    (tmp_path / "training").mkdir()
    raises(
        [tmp_path / "training" / "lidar", "missing component directory"],
        lambda: WaymoSource(tmp_path).segment_names(),
    )
    raises(
        [tmp_path / "validation", "no split directory 'validation'", "training"],
        lambda: WaymoSource(tmp_path, split="validation").segment_names(),
    )
    (tmp_path / "training" / "lidar").mkdir()
    (tmp_path / "training" / "lidar" / "notes.txt").write_text("no parquet here")
    raises(
        [tmp_path / "training" / "lidar", "no segments"],
        lambda: WaymoSource(tmp_path).segment_names(),
    )


def test_image_with_too_few_values(root):
    lidar = path_of(root, "lidar")
    col = "[LiDARComponent].range_image_return1.values"
    rewrite(root, "lidar", lambda t: replace(t, col, pc.list_slice(t[col], 0, 100)))
    frames = WaymoSource(root).frames(NAME)  # the small columns are fine; the first image is not
    raises([lidar, col, "has 100 values", "[8, 32, 4] needs 1024"], lambda: next(frames))


def test_no_top_rows(root):
    rewrite(root, "lidar_pose", lambda t: t.slice(0, 0))
    raises([path_of(root, "lidar_pose"), "no TOP LiDAR rows"], lambda: read_all(root))


def test_pose_shape_disagrees_with_the_range_image(root):
    col = "[LiDARPoseComponent].range_image_return1.shape"
    shapes = pa.array([[8, 16, 6]] * 4, pa.list_(pa.int32(), 3))
    path = rewrite(root, "lidar_pose", lambda t: replace(t, col, shapes))
    raises([path, "has shape [8, 16, 6], expected [8, 32, 6]"], lambda: read_all(root))


def test_rows_of_another_segment(root):
    def other_segment(t):
        return replace(t, "key.segment_context_name", pa.array(["seg-b"] * t.num_rows))

    path = rewrite(root, "vehicle_pose", other_segment)
    raises([path, "rows of segment 'seg-b'", f"file of segment '{NAME}'"], lambda: read_all(root))


def test_unknown_box_type(root):
    def bad_type(t):
        types = t["[LiDARBoxComponent].type"].to_numpy().copy()
        types[0] = 9
        return replace(t, "[LiDARBoxComponent].type", pa.array(types, pa.int8()))

    path = rewrite(root, "lidar_box", bad_type)
    raises([path, "[LiDARBoxComponent].type", "value 9"], lambda: read_all(root))


def test_two_top_calibration_rows(root):
    path = rewrite(root, "lidar_calibration", lambda t: pa.concat_tables([t, t]))
    raises([path, "expected one TOP LiDAR row", "found 2"], lambda: read_all(root))


def test_inclination_values_that_do_not_fit_the_image(root):
    col = "[LiDARCalibrationComponent].beam_inclination.values"
    values = pa.array([[-0.3, -0.1, 0.0]], pa.list_(pa.float64()))
    path = rewrite(root, "lidar_calibration", lambda t: replace(t, col, values))
    # found when the segment is opened, before any image is read
    raises(
        [path, col, "3 values for range images of 8 rows"], lambda: WaymoSource(root).frames(NAME)
    )


def test_bad_arguments(good_root):
    with pytest.raises(WaymoFormatError, match=r"return_index must be 1 .* got 3"):
        WaymoSource(good_root, return_index=3)
    with pytest.raises(WaymoFormatError, match=r"segments must be a list .* string 'seg-a'"):
        WaymoSource(good_root, segments="seg-a")
    with pytest.raises(WaymoFormatError, match=r"segments lists 'seg-a' twice"):
        WaymoSource(good_root, segments=["seg-a", "seg-a"])
    with pytest.raises(WaymoFormatError, match=r"split must be .* got '../x'"):
        WaymoSource(good_root, split="../x")
    with pytest.raises(WaymoFormatError, match=r"root must be a directory path, got None"):
        WaymoSource(None)
    raises(
        [good_root / "training" / "lidar", "'seg-z'", "1 segments present"],
        lambda: WaymoSource(good_root, segments=["seg-a", "seg-z"]).segment_names(),
    )


def test_writer_rejects_bad_input(tmp_path):
    frames = list(small_frames(3))
    with pytest.raises(ValueError, match="no frames"):
        write_segment_v2([], tmp_path, "training", NAME)
    with pytest.raises(ValueError, match=r"frame 1 .* timestamps must increase"):
        write_segment_v2([frames[1], frames[0]], tmp_path, "training", NAME)
    with pytest.raises(ValueError, match="segment name must be"):
        write_segment_v2(frames, tmp_path, "training", "a/b")
    pointsonly = Frame(NAME, T0, np.eye(4), frames[0].calibration, points=np.zeros((3, 4)))
    with pytest.raises(ValueError, match=r"frame 0 .* needs a range_image"):
        write_segment_v2([pointsonly], tmp_path, "training", NAME)
    # nothing half-written is left behind, and nothing looks like a segment
    leftovers = [p for p in tmp_path.rglob("*") if p.is_file()]
    assert leftovers == []
