"""Write Frames (e.g. simulated segments) in the Waymo Open Dataset v2 layout.

``write_segment_v2(frames, root, split, name)`` writes the five components the reader uses,
with the v2 column names and declared types: keys ``key.*``; range images and
per-pixel poses as a flat float32 value list plus an int32 ``[H, W, C]`` shape (row-major);
4 x 4 transforms as 16 float64 values, row-major; boxes as flat ``box.center.x`` ... columns.
Each file is written to a temporary name and renamed when complete.
"""

from __future__ import annotations

import math
import os
import uuid
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from dpocc.sources.frame import Boxes, Frame
from dpocc.sources.waymo.schema import (
    BOX,
    BOX_ACCELERATION,
    BOX_CENTER,
    BOX_DIFFICULTY,
    BOX_HEADING,
    BOX_NUM_POINTS,
    BOX_NUM_TOP_POINTS,
    BOX_SIZE,
    BOX_SPEED,
    BOX_TYPE,
    CAL_EXTRINSIC,
    CAL_INC_MAX,
    CAL_INC_MIN,
    CAL_INC_VALUES,
    CALIBRATION,
    COMPONENTS,
    KEY_LASER,
    KEY_OBJECT,
    KEY_SEGMENT,
    KEY_TIMESTAMP,
    LIDAR,
    LIDAR_POSE,
    POSE_SHAPE,
    POSE_VALUES,
    TOP,
    VEHICLE_POSE,
    VPOSE_TRANSFORM,
    component_schema,
    lidar_values,
)

__all__ = ["export_simulated", "points_in_box_counts", "pose_to_euler", "write_segment_v2"]


def pose_to_euler(transform: np.ndarray) -> np.ndarray:
    """``(6,)`` roll, pitch, yaw (rad), x, y, z (m) of a ``(4, 4)`` pose with
    ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (the inverse of
    :func:`dpocc.sources.frame.euler_to_rotation`; pitch in [-pi/2, pi/2])."""
    m = np.asarray(transform, dtype=np.float64).reshape(4, 4)
    r = m[:3, :3]
    yaw = math.atan2(r[1, 0], r[0, 0])
    pitch = math.atan2(-r[2, 0], math.hypot(r[2, 1], r[2, 2]))
    roll = math.atan2(r[2, 1], r[2, 2])
    return np.array([roll, pitch, yaw, m[0, 3], m[1, 3], m[2, 3]], dtype=np.float64)


def points_in_box_counts(points: np.ndarray, boxes: Boxes) -> np.ndarray:
    """Number of ``points`` ``(N, >=3)`` (m, vehicle frame) inside each upright box,
    ``(len(boxes),)`` int64 (faces included)."""
    pts = np.asarray(points, dtype=np.float64)[:, :3]
    counts = np.zeros(len(boxes), dtype=np.int64)
    if len(pts) == 0 or len(boxes) == 0:
        return counts
    order = np.argsort(pts[:, 0], kind="stable")
    xs = pts[order, 0]
    for i in range(len(boxes)):
        c, (length, width, height), h = boxes.center[i], boxes.size[i], boxes.heading[i]
        reach = 0.5 * math.hypot(length, width)
        a, b = np.searchsorted(xs, [c[0] - reach, c[0] + reach], side="left")
        p = pts[order[a:b]] - c
        cos_h, sin_h = math.cos(h), math.sin(h)
        u = p[:, 0] * cos_h + p[:, 1] * sin_h
        v = -p[:, 0] * sin_h + p[:, 1] * cos_h
        inside = (
            (np.abs(u) <= length / 2) & (np.abs(v) <= width / 2) & (np.abs(p[:, 2]) <= height / 2)
        )
        counts[i] = int(inside.sum())
    return counts


def _list_cell(values: np.ndarray, dtype: pa.DataType) -> pa.ListArray:
    flat = pa.array(np.ascontiguousarray(values).ravel(), type=dtype)
    return pa.ListArray.from_arrays(pa.array([0, len(flat)], type=pa.int32()), flat)


def _shape_cell(shape: Sequence[int]) -> pa.Array:
    return pa.array([list(int(s) for s in shape)], type=pa.list_(pa.int32(), 3))


def _transform_cells(mats: Sequence[np.ndarray]) -> pa.Array:
    rows = [np.asarray(m, dtype=np.float64).reshape(16).tolist() for m in mats]
    return pa.array(rows, type=pa.list_(pa.float64(), 16))


def _check_name(name: str) -> None:
    if not isinstance(name, str) or not name or "/" in name or os.sep in name or name[0] == ".":
        raise ValueError(
            f"segment name must be a non-empty file name without '/' that does not start "
            f"with '.', got {name!r}"
        )


def write_segment_v2(
    frames: Iterable[Frame],
    root: str | os.PathLike,
    split: str,
    name: str,
    *,
    compression: str = "zstd",
) -> dict[str, Path]:
    """Write one segment in the v2 layout ``{root}/{split}/{component}/{name}.parquet``.

    Args:
        frames: the segment's frames in time order (strictly increasing timestamps), each with
            a ``range_image`` ``(H, W, C)`` (written as the TOP first return) and the same
            calibration; ``range_image_pose`` ``(H, W, 6)`` is written as the per-pixel pose,
            or, when None, ``world_from_vehicle`` for every pixel.
        root: dataset root directory.
        split: split directory (``training``, ...).
        name: segment context name, used as the file name and ``key.segment_context_name``.
        compression: parquet codec (``zstd``, ``snappy``, ``none``, ...). zstd stores the
            per-pixel poses (constant along each column) in about 1 % of their size.

    Written columns (all TOP, ``key.laser_name`` = 1): ``lidar`` return 1 = the range image,
    return 2 = no returns (range -1); ``lidar_pose``; ``lidar_calibration`` (extrinsic,
    inclination min / max / values); ``vehicle_pose``; ``lidar_box`` with type, centre, size,
    heading, ``key.laser_object_id`` = track id and the number of points inside the box (the
    optional speed, acceleration and difficulty columns are null). Rows of ``lidar`` and
    ``lidar_pose`` are streamed to disk one frame per row group.

    Returns:
        component name -> written file.

    Raises:
        ValueError: for a bad name, no frames, a frame without a range image, timestamps that
            do not increase, a calibration that changes, mismatched pose shapes.
    """
    _check_name(name)
    if not isinstance(split, str) or not split or "/" in split:
        raise ValueError(f"split must be a directory name such as 'training', got {split!r}")
    base = Path(root) / split
    finals = {c: base / c / f"{name}.parquet" for c in COMPONENTS}
    tag = f"{os.getpid()}-{uuid.uuid4().hex[:8]}"
    temps = {c: p.parent / f".{name}.parquet.tmp-{tag}" for c, p in finals.items()}
    for p in finals.values():
        p.parent.mkdir(parents=True, exist_ok=True)
    writers: dict[str, pq.ParquetWriter] = {}
    try:
        for c in (LIDAR, LIDAR_POSE):
            writers[c] = pq.ParquetWriter(
                temps[c],
                component_schema(c),
                compression=compression,
                use_dictionary=[KEY_SEGMENT],
                write_statistics=[KEY_SEGMENT, KEY_TIMESTAMP, KEY_LASER],
            )
        summary = _write_rows(frames, name, writers)
        for w in writers.values():
            w.close()
        writers.clear()
        _write_small(summary, name, temps, compression)
        for c in COMPONENTS:
            os.replace(temps[c], finals[c])
    except BaseException:
        for w in writers.values():
            w.close()
        for p in temps.values():
            p.unlink(missing_ok=True)
        raise
    return finals


def _write_rows(
    frames: Iterable[Frame], name: str, writers: dict[str, pq.ParquetWriter]
) -> dict[str, Any]:
    r1, s1 = lidar_values(1)
    r2, s2 = lidar_values(2)
    stamps: list[int] = []
    poses: list[np.ndarray] = []
    boxes: list[tuple[int, Boxes, np.ndarray]] = []
    calibration = None
    for k, frame in enumerate(frames):
        where = f"frame {k} (timestamp {frame.timestamp_micros})"
        image = frame.range_image
        if image is None:
            raise ValueError(f"{where}: write_segment_v2 needs a range_image, the frame has none")
        image = np.asarray(image, dtype=np.float32)
        if image.ndim != 3:
            raise ValueError(f"{where}: range_image must be (H, W, C), got {image.shape}")
        ts = int(frame.timestamp_micros)
        if stamps and ts <= stamps[-1]:
            raise ValueError(f"{where}: timestamps must increase, previous was {stamps[-1]}")
        cal = frame.calibration
        if calibration is None:
            calibration = cal
        elif not (
            np.array_equal(cal.extrinsic, calibration.extrinsic)
            and np.array_equal(cal.beam_inclinations, calibration.beam_inclinations)
        ):
            raise ValueError(f"{where}: the calibration differs from frame 0 (one per segment)")
        h, w = image.shape[:2]
        if frame.range_image_pose is None:
            pose = np.broadcast_to(
                pose_to_euler(frame.world_from_vehicle).astype(np.float32), (h, w, 6)
            )
        else:
            pose = np.asarray(frame.range_image_pose, dtype=np.float32)
            if pose.shape != (h, w, 6):
                raise ValueError(
                    f"{where}: range_image_pose must be ({h}, {w}, 6), got {pose.shape}"
                )
        none = np.zeros_like(image)
        none[..., 0] = -1.0
        keys = {
            KEY_SEGMENT: pa.array([name], pa.string()),
            KEY_TIMESTAMP: pa.array([ts], pa.int64()),
            KEY_LASER: pa.array([TOP], pa.int8()),
        }
        lidar_row = {
            **keys,
            r1: _list_cell(image, pa.float32()),
            s1: _shape_cell(image.shape),
            r2: _list_cell(none, pa.float32()),
            s2: _shape_cell(none.shape),
        }
        pose_row = {
            **keys,
            POSE_VALUES: _list_cell(pose, pa.float32()),
            POSE_SHAPE: _shape_cell(pose.shape),
        }
        writers[LIDAR].write_table(pa.table(lidar_row, schema=component_schema(LIDAR)))
        writers[LIDAR_POSE].write_table(pa.table(pose_row, schema=component_schema(LIDAR_POSE)))
        if len(frame.boxes):
            counts = points_in_box_counts(frame.points_vehicle(), frame.boxes)
        else:
            counts = np.zeros(0, dtype=np.int64)
        boxes.append((ts, frame.boxes, counts))
        stamps.append(ts)
        poses.append(frame.world_from_vehicle)
    if not stamps:
        raise ValueError(f"segment {name!r}: no frames to write")
    return {"stamps": stamps, "poses": poses, "boxes": boxes, "calibration": calibration}


def _write_small(
    summary: dict[str, Any], name: str, temps: dict[str, Path], compression: str
) -> None:
    stamps = summary["stamps"]
    n = len(stamps)
    vpose = {
        KEY_SEGMENT: pa.array([name] * n, pa.string()),
        KEY_TIMESTAMP: pa.array(stamps, pa.int64()),
        VPOSE_TRANSFORM: _transform_cells(summary["poses"]),
    }
    _write(temps[VEHICLE_POSE], vpose, VEHICLE_POSE, compression)

    cal = summary["calibration"]
    inc = cal.beam_inclinations
    calib = {
        KEY_SEGMENT: pa.array([name], pa.string()),
        KEY_LASER: pa.array([TOP], pa.int8()),
        CAL_EXTRINSIC: _transform_cells([cal.extrinsic]),
        CAL_INC_MIN: pa.array([float(inc.min())], pa.float64()),
        CAL_INC_MAX: pa.array([float(inc.max())], pa.float64()),
        CAL_INC_VALUES: pa.array([inc.tolist()], pa.list_(pa.float64())),
    }
    _write(temps[CALIBRATION], calib, CALIBRATION, compression)

    rows = summary["boxes"]
    total = sum(len(b) for _, b, _ in rows)
    ts = np.concatenate([np.full(len(b), t, dtype=np.int64) for t, b, _ in rows])
    center = np.concatenate([b.center for _, b, _ in rows]).reshape(total, 3)
    size = np.concatenate([b.size for _, b, _ in rows]).reshape(total, 3)
    heading = np.concatenate([b.heading for _, b, _ in rows])
    types = np.concatenate([b.type for _, b, _ in rows]).astype(np.int8)
    ids = [str(t) for _, b, _ in rows for t in b.track_id]
    counts = np.concatenate([c for _, _, c in rows]).astype(np.int64)
    box: dict[str, pa.Array] = {
        KEY_SEGMENT: pa.array([name] * total, pa.string()),
        KEY_TIMESTAMP: pa.array(ts, pa.int64()),
        KEY_OBJECT: pa.array(ids, pa.string()),
    }
    for k, col in enumerate(BOX_CENTER):
        box[col] = pa.array(center[:, k], pa.float64())
    for k, col in enumerate(BOX_SIZE):
        box[col] = pa.array(size[:, k], pa.float64())
    box[BOX_HEADING] = pa.array(heading, pa.float64())
    box[BOX_TYPE] = pa.array(types, pa.int8())
    box[BOX_NUM_POINTS] = pa.array(counts, pa.int64())
    box[BOX_NUM_TOP_POINTS] = pa.array(counts, pa.int64())
    for col in (*BOX_SPEED, *BOX_ACCELERATION):
        box[col] = pa.nulls(total, pa.float64())
    for col in BOX_DIFFICULTY:
        box[col] = pa.nulls(total, pa.int8())
    _write(temps[BOX], box, BOX, compression)


def _write(path: Path, columns: dict[str, pa.Array], component: str, compression: str) -> None:
    table = pa.table(columns, schema=component_schema(component))
    pq.write_table(table, path, compression=compression)


def export_simulated(
    out: str | os.PathLike,
    *,
    seed: int = 0,
    segments: int = 2,
    frames: int = 200,
    columns: int = 2650,
    beams: int = 64,
    split: str = "training",
    scene: Any = None,
    agents: Any = None,
    lidar: Any = None,
    compression: str = "zstd",
) -> list[str]:
    """Simulate segments (:class:`dpocc.sources.sim.SimSource`) and write them in the v2
    layout under ``out``, each under its simulator name (``sim-{seed}-{i:04d}``).

    Args:
        out: dataset root to write.
        seed, segments, frames: the simulator's seed, number of segments, frames per segment.
        columns, beams: range-image size (Waymo TOP: 64 x 2650).
        split: split directory.
        scene, agents, lidar: further simulator settings (mappings; ``lidar`` is merged with
            ``columns`` and ``beams``).
        compression: parquet codec.

    Returns:
        The segment names written.
    """
    from dpocc.sources.sim import SimSource

    lidar_cfg = {**dict(lidar or {}), "columns": int(columns), "beams": int(beams)}
    src = SimSource(
        num_segments=segments,
        seed=seed,
        frames_per_segment=frames,
        scene=scene,
        agents=agents,
        lidar=lidar_cfg,
    )
    names = src.segment_names()
    for name in names:
        write_segment_v2(src.frames(name), out, split, name, compression=compression)
    return names
