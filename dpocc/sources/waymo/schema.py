"""Column names, declared Arrow types and type checks of the Waymo Open Dataset v2 components.

A v2 root holds ``{root}/{split}/{component}/{segment_context_name}.parquet``.
Column names are the flattened v2 names: keys ``key.<field>``, component fields
``[<ComponentClass>].<field>.<subfield>``. Images are stored as a flat value list plus a
``shape`` list (row-major, ``[H, W, C]``); 4 x 4 transforms as 16 doubles, row-major.

Only the columns the reader needs are checked; a file may hold more.
"""

from __future__ import annotations

from pathlib import Path

import pyarrow as pa

__all__ = [
    "BOX",
    "CALIBRATION",
    "COMPONENTS",
    "KEY_LASER",
    "KEY_OBJECT",
    "KEY_SEGMENT",
    "KEY_TIMESTAMP",
    "LIDAR",
    "LIDAR_POSE",
    "TOP",
    "VEHICLE_POSE",
    "WaymoFormatError",
    "check_columns",
    "component_schema",
    "kind_of",
    "lidar_values",
    "required_columns",
]

TOP = 1
"""``key.laser_name`` of the TOP LiDAR (``LaserName.TOP``)."""

LIDAR = "lidar"
LIDAR_POSE = "lidar_pose"
CALIBRATION = "lidar_calibration"
BOX = "lidar_box"
VEHICLE_POSE = "vehicle_pose"
COMPONENTS = (LIDAR, CALIBRATION, LIDAR_POSE, BOX, VEHICLE_POSE)
"""The five components the reader needs (directory names under ``{root}/{split}``)."""

KEY_SEGMENT = "key.segment_context_name"
KEY_TIMESTAMP = "key.frame_timestamp_micros"
KEY_LASER = "key.laser_name"
KEY_OBJECT = "key.laser_object_id"

_LIDAR = "[LiDARComponent]"
_POSE = "[LiDARPoseComponent]"
_CAL = "[LiDARCalibrationComponent]"
_BOX = "[LiDARBoxComponent]"
_VPOSE = "[VehiclePoseComponent]"

CAL_EXTRINSIC = f"{_CAL}.extrinsic.transform"
CAL_INC_MIN = f"{_CAL}.beam_inclination.min"
CAL_INC_MAX = f"{_CAL}.beam_inclination.max"
CAL_INC_VALUES = f"{_CAL}.beam_inclination.values"
VPOSE_TRANSFORM = f"{_VPOSE}.world_from_vehicle.transform"
BOX_CENTER = tuple(f"{_BOX}.box.center.{a}" for a in "xyz")
BOX_SIZE = tuple(f"{_BOX}.box.size.{a}" for a in "xyz")
BOX_HEADING = f"{_BOX}.box.heading"
BOX_TYPE = f"{_BOX}.type"
BOX_NUM_POINTS = f"{_BOX}.num_lidar_points_in_box"
BOX_NUM_TOP_POINTS = f"{_BOX}.num_top_lidar_points_in_box"
BOX_SPEED = tuple(f"{_BOX}.speed.{a}" for a in "xyz")
BOX_ACCELERATION = tuple(f"{_BOX}.acceleration.{a}" for a in "xyz")
BOX_DIFFICULTY = (f"{_BOX}.difficulty_level.detection", f"{_BOX}.difficulty_level.tracking")
POSE_VALUES = f"{_POSE}.range_image_return1.values"
POSE_SHAPE = f"{_POSE}.range_image_return1.shape"


def lidar_values(return_index: int) -> tuple[str, str]:
    """``(values, shape)`` column names of the LiDAR component's return 1 or 2."""
    if return_index not in (1, 2):
        raise ValueError(f"return_index must be 1 or 2, got {return_index!r}")
    base = f"{_LIDAR}.range_image_return{return_index}"
    return f"{base}.values", f"{base}.shape"


class WaymoFormatError(ValueError):
    """A Waymo v2 root, file or column is not what the reader needs; the message names the
    file (or directory) and the problem."""


# ---------------------------------------------------------------------------------- type kinds
# "string", "int", "float": scalars; "float_list", "int_list": list, large_list or
# fixed_size_list of those. Floats of any width are accepted (real files store some declared
# float64 columns as float32); the reader casts.


def kind_of(t: pa.DataType) -> str | None:
    """The kind of an Arrow type: ``string``, ``int``, ``float``, ``float_list``, ``int_list``,
    or None for anything else."""
    if pa.types.is_dictionary(t):
        t = t.value_type
    if pa.types.is_string(t) or pa.types.is_large_string(t):
        return "string"
    if pa.types.is_integer(t):
        return "int"
    if pa.types.is_floating(t):
        return "float"
    if pa.types.is_list(t) or pa.types.is_large_list(t) or pa.types.is_fixed_size_list(t):
        inner = kind_of(t.value_type)
        if inner in ("int", "float"):
            return f"{inner}_list"
    return None


def check_columns(path: Path, schema: pa.Schema, wanted: dict[str, str]) -> None:
    """Check that ``schema`` (of the file ``path``) has every column of ``wanted`` (name ->
    kind) with a type of that kind.

    Raises:
        WaymoFormatError: naming the file, the missing column(s) or the column, its type and
            the kind expected.
    """
    names = set(schema.names)
    missing = [c for c in wanted if c not in names]
    if missing:
        have = sorted(names)
        shown = ", ".join(have[:12]) + (f", ... ({len(have)} columns)" if len(have) > 12 else "")
        raise WaymoFormatError(
            f"{path}: missing column(s) {', '.join(missing)} (the file has: {shown})"
        )
    for col, kind in wanted.items():
        t = schema.field(col).type
        got = kind_of(t)
        if got != kind:
            raise WaymoFormatError(
                f"{path}: column {col} has type {t}, expected {_KIND_TEXT[kind]}"
            )


_KIND_TEXT = {
    "string": "a string",
    "int": "an integer",
    "float": "a float (float32 or float64)",
    "float_list": "a list of floats",
    "int_list": "a list of integers",
}

# ------------------------------------------------------------------------ declared schemas
# The types the v2 release declares (waymo_open_dataset/v2/perception/*.py); the writer uses
# them. Key strings are plain strings.

_VALUES = pa.list_(pa.float32())
_SHAPE = pa.list_(pa.int32(), 3)
_TRANSFORM = pa.list_(pa.float64(), 16)


def component_schema(component: str) -> pa.Schema:
    """The declared Arrow schema of one component (the columns the writer produces)."""
    seg = (KEY_SEGMENT, pa.string())
    ts = (KEY_TIMESTAMP, pa.int64())
    laser = (KEY_LASER, pa.int8())
    if component == LIDAR:
        r1, s1 = lidar_values(1)
        r2, s2 = lidar_values(2)
        return pa.schema([seg, ts, laser, (r1, _VALUES), (s1, _SHAPE), (r2, _VALUES), (s2, _SHAPE)])
    if component == LIDAR_POSE:
        return pa.schema([seg, ts, laser, (POSE_VALUES, _VALUES), (POSE_SHAPE, _SHAPE)])
    if component == CALIBRATION:
        return pa.schema(
            [
                seg,
                laser,
                (CAL_EXTRINSIC, _TRANSFORM),
                (CAL_INC_MIN, pa.float64()),
                (CAL_INC_MAX, pa.float64()),
                (CAL_INC_VALUES, pa.list_(pa.float64())),
            ]
        )
    if component == BOX:
        f64 = pa.float64()
        fields = [seg, ts, (KEY_OBJECT, pa.string())]
        fields += [(c, f64) for c in BOX_CENTER] + [(c, f64) for c in BOX_SIZE]
        fields += [(BOX_HEADING, f64), (BOX_TYPE, pa.int8())]
        fields += [(BOX_NUM_POINTS, pa.int64()), (BOX_NUM_TOP_POINTS, pa.int64())]
        fields += [(c, f64) for c in BOX_SPEED] + [(c, f64) for c in BOX_ACCELERATION]
        fields += [(c, pa.int8()) for c in BOX_DIFFICULTY]
        return pa.schema(fields)
    if component == VEHICLE_POSE:
        return pa.schema([seg, ts, (VPOSE_TRANSFORM, _TRANSFORM)])
    raise ValueError(f"unknown component {component!r}; expected one of {COMPONENTS}")


def required_columns(component: str, return_index: int = 1) -> dict[str, str]:
    """Columns (name -> kind) the reader needs from ``component``."""
    seg = {KEY_SEGMENT: "string"}
    frame = {**seg, KEY_TIMESTAMP: "int"}
    if component == LIDAR:
        values, shape = lidar_values(return_index)
        return {**frame, KEY_LASER: "int", values: "float_list", shape: "int_list"}
    if component == LIDAR_POSE:
        return {**frame, KEY_LASER: "int", POSE_VALUES: "float_list", POSE_SHAPE: "int_list"}
    if component == CALIBRATION:
        return {
            **seg,
            KEY_LASER: "int",
            CAL_EXTRINSIC: "float_list",
            CAL_INC_MIN: "float",
            CAL_INC_MAX: "float",
        }
    if component == BOX:
        cols = {**frame, KEY_OBJECT: "string"}
        cols.update(dict.fromkeys(BOX_CENTER + BOX_SIZE + (BOX_HEADING,), "float"))
        cols[BOX_TYPE] = "int"
        return cols
    if component == VEHICLE_POSE:
        return {**frame, VPOSE_TRANSFORM: "float_list"}
    raise ValueError(f"unknown component {component!r}; expected one of {COMPONENTS}")
