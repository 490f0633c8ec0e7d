"""``WaymoSource``: Frames from a Waymo Open Dataset v2 (parquet) root, TOP LiDAR only.

Per segment the reader first scans the small columns (keys and image shapes of ``lidar`` and
``lidar_pose``; the whole of ``vehicle_pose``, ``lidar_box`` and ``lidar_calibration``), checks
that the components agree, and then streams the large value lists of ``lidar`` and
``lidar_pose`` one row at a time (``ParquetFile.iter_batches`` over the row groups that hold TOP
rows, with buffered reads), so a segment's range images never sit in memory together. What is
read and why: docs/decisions.md, "Waymo Open Dataset" and "Range image geometry".
"""

from __future__ import annotations

import os
from collections import OrderedDict
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from dpocc.schema import WaymoConfig
from dpocc.sources.frame import Boxes, Frame, LidarCalibration, ObjectType
from dpocc.sources.waymo.schema import (
    BOX,
    BOX_CENTER,
    BOX_HEADING,
    BOX_SIZE,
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
    WaymoFormatError,
    check_columns,
    kind_of,
    lidar_values,
    required_columns,
)

__all__ = ["CACHE_BYTES", "SegmentReader", "WaymoSource"]

_READ_BUFFER = 1 << 22
"""Bytes per buffered read of a column chunk (so a large row group is never read at once)."""

CACHE_BYTES = 128 << 20
"""Per image component, the most bytes of rows kept when a file's rows are not in time order
(then rows passed over on the way to an earlier frame are kept instead of read again)."""

_BOX_TYPES = frozenset(int(t) for t in ObjectType)


class WaymoSource:
    """Frames of the TOP LiDAR from a Waymo Open Dataset v2 root.

    The defaults are :class:`dpocc.schema.WaymoConfig`'s (the ``source=waymo`` config).

    Args:
        root: directory holding ``{split}/{component}/{segment_context_name}.parquet`` for the
            components ``lidar``, ``lidar_calibration``, ``lidar_pose``, ``lidar_box`` and
            ``vehicle_pose``.
        split: sub-directory of ``root`` (``training``, ``validation``, ``testing``).
        segments: segment context names to use, in this order; None lists every segment of
            the split (sorted).
        return_index: 1 for the first return (the paper's input) or 2 for the
            second; the per-pixel pose is the first return's either way (Waymo stores one).

    Frames carry the range image ``(64, 2650, 4)`` float32 (range m, intensity, elongation,
    no-label-zone; row 0 the highest beam), the per-pixel pose ``(64, 2650, 6)`` float32, the
    frame pose, the TOP calibration and the labelled boxes (vehicle frame; track id =
    ``key.laser_object_id``). The object only holds its arguments: it is picklable and
    ``frames(name)`` works in any process.

    Raises:
        WaymoFormatError: (a ``ValueError``) for a bad argument, a missing directory or file,
            missing or mistyped columns, components that disagree; the message names the file.
    """

    def __init__(
        self,
        root: str | os.PathLike,
        split: str = WaymoConfig.split,
        segments: Sequence[str] | None = WaymoConfig.segments,
        return_index: int = WaymoConfig.return_index,
    ) -> None:
        if root is None or not isinstance(root, str | os.PathLike) or str(root) == "":
            raise WaymoFormatError(f"WaymoSource.root must be a directory path, got {root!r}")
        if not isinstance(split, str) or not split or "/" in split or split in (".", ".."):
            raise WaymoFormatError(
                f"WaymoSource.split must be a sub-directory name such as 'training', got {split!r}"
            )
        if isinstance(return_index, bool) or return_index not in (1, 2):
            raise WaymoFormatError(
                f"WaymoSource.return_index must be 1 (first return) or 2, got {return_index!r}"
            )
        if segments is not None:
            if isinstance(segments, str | bytes):
                raise WaymoFormatError(
                    f"WaymoSource.segments must be a list of segment names or null, "
                    f"got the string {segments!r}"
                )
            try:
                segments = list(segments)  # lists, tuples, OmegaConf ListConfigs
            except TypeError:
                raise WaymoFormatError(
                    f"WaymoSource.segments must be a list of segment names or null, "
                    f"got {segments!r}"
                ) from None
            bad = [s for s in segments if not isinstance(s, str) or not s]
            if bad:
                raise WaymoFormatError(
                    f"WaymoSource.segments must hold non-empty strings, got {bad[0]!r}"
                )
            if len(set(segments)) != len(segments):
                dup = next(s for s in segments if segments.count(s) > 1)
                raise WaymoFormatError(f"WaymoSource.segments lists {dup!r} twice")
            if not segments:
                raise WaymoFormatError("WaymoSource.segments is empty; use null for all")
        self.root = str(Path(root).expanduser())
        self.split = split
        self.segments = tuple(segments) if segments is not None else None
        self.return_index = int(return_index)

    def __repr__(self) -> str:
        seg = "all" if self.segments is None else f"{len(self.segments)} listed"
        return (
            f"WaymoSource(root={self.root!r}, split={self.split!r}, segments={seg}, "
            f"return_index={self.return_index})"
        )

    # ------------------------------------------------------------------------- layout
    @property
    def split_dir(self) -> Path:
        """``{root}/{split}``."""
        return Path(self.root) / self.split

    def component_path(self, component: str, name: str) -> Path:
        """``{root}/{split}/{component}/{name}.parquet``."""
        if component not in COMPONENTS:
            raise ValueError(f"unknown component {component!r}; expected one of {COMPONENTS}")
        return self.split_dir / component / f"{name}.parquet"

    def _check_dirs(self) -> Path:
        root = Path(self.root)
        if not root.is_dir():
            raise WaymoFormatError(f"{root}: WaymoSource.root is not a directory")
        split_dir = self.split_dir
        if not split_dir.is_dir():
            have = sorted(p.name for p in root.iterdir() if p.is_dir())
            raise WaymoFormatError(
                f"{split_dir}: no split directory {self.split!r} under the root "
                f"(sub-directories: {have or 'none'})"
            )
        lidar_dir = split_dir / LIDAR
        if not lidar_dir.is_dir():
            raise WaymoFormatError(
                f"{lidar_dir}: missing component directory {LIDAR!r}: no segments under "
                f"{split_dir} (expected {{component}}/{{segment}}.parquet for "
                f"{', '.join(COMPONENTS)})"
            )
        return lidar_dir

    def segment_names(self) -> list[str]:
        """The segment context names: the ``lidar`` files of the split (sorted), or the
        ``segments`` given; each is checked to have all five component files.

        Raises:
            WaymoFormatError: for a missing root or split directory, a split without
                segments, a listed segment that is not there, a missing component file.
        """
        lidar_dir = self._check_dirs()
        found = sorted(p.name[: -len(".parquet")] for p in lidar_dir.glob("*.parquet"))
        if not found:
            raise WaymoFormatError(
                f"{lidar_dir}: no segments (no *.parquet files) in the split {self.split!r}"
            )
        if self.segments is None:
            names = found
        else:
            known = set(found)
            unknown = [s for s in self.segments if s not in known]
            if unknown:
                raise WaymoFormatError(
                    f"{lidar_dir}: WaymoSource.segments names {len(unknown)} segment(s) without "
                    f"a file here, e.g. {unknown[0]!r} ({len(found)} segments present)"
                )
            names = list(self.segments)
        for name in names:
            for component in COMPONENTS:
                _check_file(self.component_path(component, name), component, name)
        return names

    # ------------------------------------------------------------------------- frames
    def reader(self, name: str) -> SegmentReader:
        """Open and check one segment (keys, poses, boxes, calibration; no range images)."""
        self._check_dirs()
        paths = {c: self.component_path(c, name) for c in COMPONENTS}
        return SegmentReader(paths, name, self.return_index)

    def frames(self, name: str) -> Iterator[Frame]:
        """The frames of segment ``name`` in time order.

        The segment is checked when this is called; range images are read as the iterator
        advances.
        """
        return self.reader(name).frames()

    def segment_info(self, name: str) -> dict[str, Any]:
        """A summary of one segment from its small columns: frames, first and last timestamp
        (microseconds), range-image shape, box rows, laser names present."""
        return self.reader(name).info()


def _check_file(path: Path, component: str, name: str) -> None:
    if not path.is_file():
        raise WaymoFormatError(
            f"{path}: missing component file: segment {name!r} has no {component!r} component"
        )


class SegmentReader:
    """One segment's components, checked; :meth:`frames` streams the range images.

    Args:
        paths: component name -> parquet file.
        name: the segment context name (the files' ``key.segment_context_name``).
        return_index: 1 or 2.
        cache_bytes: per image component, the most bytes of rows kept while the file's rows
            are read out of time order (see :data:`CACHE_BYTES`).

    After :meth:`frames` finishes, ``rows_decoded`` gives the rows decoded per image
    component (every row once when the rows are in time order or fit the cache).
    """

    def __init__(
        self,
        paths: dict[str, Path],
        name: str,
        return_index: int = 1,
        cache_bytes: int = CACHE_BYTES,
    ) -> None:
        self.paths = {c: Path(p) for c, p in paths.items()}
        self.name = name
        self.return_index = return_index
        self.cache_bytes = cache_bytes
        self.rows_decoded: dict[str, int] = {}
        self.values_column, self.shape_column = lidar_values(return_index)
        for component in COMPONENTS:
            _check_file(self.paths[component], component, name)
        self._read_lidar_keys()
        self._read_vehicle_pose()
        self._read_boxes()
        self._read_calibration()
        self._calibrations: dict[int, LidarCalibration] = {}
        for beams in sorted({shape[0] for shape in self._lidar["shapes"].values()}):
            self.calibration(beams)  # inclinations that do not fit fail here, not mid-segment

    # ------------------------------------------------------------------ small columns
    def _open(self, component: str) -> tuple[pq.ParquetFile, Path]:
        path = self.paths[component]
        try:
            pf = pq.ParquetFile(path, buffer_size=_READ_BUFFER, pre_buffer=False)
        except (pa.ArrowException, OSError) as exc:
            raise WaymoFormatError(f"{path}: not a readable parquet file ({exc})") from None
        check_columns(path, pf.schema_arrow, required_columns(component, self.return_index))
        return pf, path

    def _read(self, component: str, columns: list[str]) -> tuple[pa.Table, Path]:
        pf, path = self._open(component)
        try:
            table = pf.read(columns=columns, use_threads=False)
        except (pa.ArrowException, OSError) as exc:
            raise WaymoFormatError(f"{path}: cannot read columns {columns} ({exc})") from None
        finally:
            pf.close()
        self._check_segment(path, table)
        return table, path

    def _check_segment(self, path: Path, table: pa.Table) -> None:
        seg = table.column(KEY_SEGMENT)
        if seg.null_count:
            raise WaymoFormatError(f"{path}: column {KEY_SEGMENT} has null values")
        other = pc.unique(pc.cast(seg, pa.string())).to_pylist()
        wrong = [s for s in other if s != self.name]
        if wrong:
            raise WaymoFormatError(
                f"{path}: rows of segment {wrong[0]!r} in the file of segment {self.name!r} "
                f"({KEY_SEGMENT} must equal the file name)"
            )

    def _top_rows(self, component: str, shape_column: str) -> dict[str, Any]:
        """Row indices, timestamps and image shapes of the TOP rows of an image component."""
        table, path = self._read(component, [KEY_SEGMENT, KEY_TIMESTAMP, KEY_LASER, shape_column])
        laser = _int_column(path, table, KEY_LASER)
        rows = np.flatnonzero(laser == TOP)
        if len(rows) == 0:
            lasers = sorted(set(laser.tolist()))
            raise WaymoFormatError(
                f"{path}: no TOP LiDAR rows ({KEY_LASER} == {TOP}); laser names present: "
                f"{lasers or 'none (empty file)'}"
            )
        stamps = _int_column(path, table, KEY_TIMESTAMP)[rows]
        _check_unique(path, stamps, "TOP rows")
        shapes = _list_rows(path, table.column(shape_column).take(pa.array(rows)), shape_column)
        bad = [i for i, s in enumerate(shapes) if len(s) != 3 or min(s) < 1]
        if bad:
            raise WaymoFormatError(
                f"{path}: column {shape_column} must be [H, W, C] with positive sizes, got "
                f"{shapes[bad[0]]} at timestamp {stamps[bad[0]]}"
            )
        return {
            "path": path,
            "rows": dict(zip(stamps.tolist(), rows.tolist(), strict=True)),
            "shapes": dict(zip(stamps.tolist(), (tuple(s) for s in shapes), strict=True)),
            "lasers": sorted(set(laser.tolist())),
        }

    def _read_lidar_keys(self) -> None:
        self._lidar = self._top_rows(LIDAR, self.shape_column)
        self._pose = self._top_rows(LIDAR_POSE, POSE_SHAPE)
        lidar_path, pose_path = self._lidar["path"], self._pose["path"]
        _same_timestamps(lidar_path, set(self._lidar["rows"]), pose_path, set(self._pose["rows"]))
        self.timestamps = np.array(sorted(self._lidar["rows"]), dtype=np.int64)
        for ts in self.timestamps.tolist():
            h, w, _ = self._lidar["shapes"][ts]
            ph, pw, pc_ = self._pose["shapes"][ts]
            if (ph, pw) != (h, w) or pc_ != 6:
                raise WaymoFormatError(
                    f"{pose_path}: per-pixel pose of timestamp {ts} has shape "
                    f"{[ph, pw, pc_]}, expected [{h}, {w}, 6] to match {lidar_path}"
                )

    def _read_vehicle_pose(self) -> None:
        table, path = self._read(VEHICLE_POSE, [KEY_SEGMENT, KEY_TIMESTAMP, VPOSE_TRANSFORM])
        stamps = _int_column(path, table, KEY_TIMESTAMP)
        _check_unique(path, stamps, "rows")
        _same_timestamps(self._lidar["path"], set(self._lidar["rows"]), path, set(stamps.tolist()))
        mats = _fixed_lists(path, table.column(VPOSE_TRANSFORM), VPOSE_TRANSFORM, 16)
        self._world_from_vehicle = {
            int(t): m.reshape(4, 4) for t, m in zip(stamps.tolist(), mats, strict=True)
        }

    def _read_boxes(self) -> None:
        cols = [KEY_SEGMENT, KEY_TIMESTAMP, KEY_OBJECT, *BOX_CENTER, *BOX_SIZE]
        table, path = self._read(BOX, [*cols, BOX_HEADING, BOX_TYPE])
        stamps = _int_column(path, table, KEY_TIMESTAMP)
        known = set(self.timestamps.tolist())
        extra = sorted(set(stamps.tolist()) - known)
        if extra:
            raise WaymoFormatError(
                f"{path}: boxes of {len(extra)} frame timestamp(s) that {self._lidar['path']} "
                f"has no TOP frame for (first: {extra[0]})"
            )
        ids = table.column(KEY_OBJECT)
        if ids.null_count:
            raise WaymoFormatError(f"{path}: column {KEY_OBJECT} has null values")
        center = np.stack([_float_column(path, table, c) for c in BOX_CENTER], axis=1)
        size = np.stack([_float_column(path, table, c) for c in BOX_SIZE], axis=1)
        heading = _float_column(path, table, BOX_HEADING)
        types = _int_column(path, table, BOX_TYPE)
        bad = sorted(set(types.tolist()) - _BOX_TYPES)
        if bad:
            raise WaymoFormatError(
                f"{path}: column {BOX_TYPE} has value {bad[0]}, expected one of "
                f"{sorted(_BOX_TYPES)} (ObjectType)"
            )
        track = np.asarray(pc.cast(ids, pa.string()).to_pylist(), dtype=str)
        order = np.argsort(stamps, kind="stable")
        sorted_ts = stamps[order]
        starts = np.searchsorted(sorted_ts, self.timestamps, side="left")
        ends = np.searchsorted(sorted_ts, self.timestamps, side="right")
        self._boxes: dict[int, Boxes] = {}
        for ts, a, b in zip(self.timestamps.tolist(), starts, ends, strict=True):
            idx = order[a:b]
            self._boxes[ts] = Boxes(center[idx], size[idx], heading[idx], types[idx], track[idx])
        self.box_rows = len(stamps)

    def _read_calibration(self) -> None:
        pf, path = self._open(CALIBRATION)
        cols = [KEY_SEGMENT, KEY_LASER, CAL_EXTRINSIC, CAL_INC_MIN, CAL_INC_MAX]
        has_values = CAL_INC_VALUES in pf.schema_arrow.names
        if has_values:
            t = pf.schema_arrow.field(CAL_INC_VALUES).type
            if kind_of(t) != "float_list" and not pa.types.is_null(t):
                pf.close()
                raise WaymoFormatError(
                    f"{path}: column {CAL_INC_VALUES} has type {t}, expected a list of floats"
                )
            cols.append(CAL_INC_VALUES)
        pf.close()
        table, path = self._read(CALIBRATION, cols)
        laser = _int_column(path, table, KEY_LASER)
        rows = np.flatnonzero(laser == TOP)
        if len(rows) != 1:
            raise WaymoFormatError(
                f"{path}: expected one TOP LiDAR row ({KEY_LASER} == {TOP}), found {len(rows)}"
            )
        top = table.take(pa.array(rows))
        self._extrinsic = _fixed_lists(path, top.column(CAL_EXTRINSIC), CAL_EXTRINSIC, 16)[0]
        self._extrinsic = self._extrinsic.reshape(4, 4)
        self._inc_min = float(_float_column(path, top, CAL_INC_MIN)[0])
        self._inc_max = float(_float_column(path, top, CAL_INC_MAX)[0])
        values = None
        if has_values:
            cell = top.column(CAL_INC_VALUES)[0]
            if cell.is_valid and len(cell) > 0:
                values = np.asarray(cell.values.to_numpy(zero_copy_only=False), dtype=np.float64)
        self._inc_values = values
        self._calibration_path = path

    def calibration(self, beams: int) -> LidarCalibration:
        """The TOP calibration for range images of ``beams`` rows.

        Inclinations are the file's ``values`` when present, else ``beams`` values spread
        uniformly between ``min`` and ``max`` (row k at ``min + (k + 0.5) / beams * (max -
        min)``, lowest first).
        """
        if beams not in self._calibrations:
            if self._inc_values is not None:
                inc = self._inc_values
                if len(inc) != beams:
                    raise WaymoFormatError(
                        f"{self._calibration_path}: {CAL_INC_VALUES} has {len(inc)} values for "
                        f"range images of {beams} rows"
                    )
                if np.any(np.diff(inc) < 0):
                    raise WaymoFormatError(
                        f"{self._calibration_path}: {CAL_INC_VALUES} must be ascending "
                        f"(lowest beam first)"
                    )
            else:
                lo, hi = self._inc_min, self._inc_max
                inc = lo + (np.arange(beams) + 0.5) / beams * (hi - lo)
            self._calibrations[beams] = LidarCalibration(self._extrinsic.copy(), inc)
        return self._calibrations[beams]

    # ------------------------------------------------------------------ frames
    def __len__(self) -> int:
        return len(self.timestamps)

    def info(self) -> dict[str, Any]:
        first = int(self.timestamps[0])
        return {
            "name": self.name,
            "frames": len(self.timestamps),
            "first_timestamp_micros": first,
            "last_timestamp_micros": int(self.timestamps[-1]),
            "range_image_shape": list(self._lidar["shapes"][first]),
            "box_rows": self.box_rows,
            "lidar_laser_names": self._lidar["lasers"],
        }

    def frames(self) -> Iterator[Frame]:
        """Yield the frames in time order, reading one range image and pose at a time."""
        lidar_path, pose_path = self._lidar["path"], self._pose["path"]
        lidar = _RowStream(
            lidar_path, self.values_column, self._lidar["rows"].values(), self.cache_bytes
        )
        pose = _RowStream(pose_path, POSE_VALUES, self._pose["rows"].values(), self.cache_bytes)
        try:
            for ts in self.timestamps.tolist():
                shape = self._lidar["shapes"][ts]
                image = _image(
                    lidar.row(self._lidar["rows"][ts]), lidar_path, self.values_column, shape, ts
                )
                pixel_pose = _image(
                    pose.row(self._pose["rows"][ts]),
                    pose_path,
                    POSE_VALUES,
                    self._pose["shapes"][ts],
                    ts,
                )
                yield Frame(
                    segment=self.name,
                    timestamp_micros=int(ts),
                    world_from_vehicle=self._world_from_vehicle[ts].copy(),
                    calibration=self.calibration(shape[0]),
                    boxes=self._boxes[ts],
                    range_image=image,
                    range_image_pose=pixel_pose,
                    points=None,
                )
        finally:
            self.rows_decoded = {LIDAR: lidar.rows_decoded, LIDAR_POSE: pose.rows_decoded}
            lidar.close()
            pose.close()


class _Cursor:
    """Forward position in one row group: the batch iterator and the current one-row batch."""

    def __init__(self, batches: Iterator[pa.RecordBatch], first: int) -> None:
        self.batches = batches
        self.batch: pa.RecordBatch | None = None
        self.first = first  # global index of the current batch's first row


class _RowStream:
    """Rows of one list column of a parquet file, read forward in one-row batches.

    Rows asked for in file order stream each row group once, holding one row. When the rows
    are asked for in another order (files not sorted by time), each row group keeps its own
    forward position (up to ``_CURSORS`` groups), and rows passed over but still wanted are
    kept, up to ``cache_bytes``; past that budget an earlier row restarts its row group
    (slower, same memory).

    Args:
        path: the parquet file.
        column: the list column to read.
        wanted: global row indices that will be asked for.
        cache_bytes: budget for rows kept out of order.
    """

    _CURSORS = 4

    def __init__(self, path: Path, column: str, wanted: Iterable[int], cache_bytes: int) -> None:
        self.path = path
        self.column = column
        self._pf = pq.ParquetFile(path, buffer_size=_READ_BUFFER, pre_buffer=False)
        md = self._pf.metadata
        sizes = [md.row_group(i).num_rows for i in range(md.num_row_groups)]
        self._starts = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        self._cursors: OrderedDict[int, _Cursor] = OrderedDict()
        self._pending = {int(i) for i in wanted}
        groups = np.searchsorted(self._starts, sorted(self._pending), side="right") - 1
        self._group_pending = dict(zip(*np.unique(groups, return_counts=True), strict=True))
        self._cache: dict[int, pa.Array] = {}
        self._cached = 0
        self._budget = int(cache_bytes)
        self.rows_decoded = 0
        self.restarts = 0

    def _keep(self, cur: _Cursor) -> None:
        """Keep the rows of ``cur``'s batch that are still wanted, within the budget."""
        batch = cur.batch
        if batch is None:
            return
        for j in range(batch.num_rows):
            r = cur.first + j
            if r in self._pending and r not in self._cache:
                cell = batch.column(0).slice(j, 1)
                size = cell.nbytes
                if self._cached + size <= self._budget:
                    self._cache[r] = cell
                    self._cached += size

    def _cursor(self, group: int, index: int) -> _Cursor:
        cur = self._cursors.get(group)
        if cur is not None and index >= cur.first:
            self._cursors.move_to_end(group)
            return cur
        if cur is not None:
            self._keep(cur)
            self.restarts += 1
        batches = self._pf.iter_batches(
            batch_size=1, row_groups=[group], columns=[self.column], use_threads=False
        )
        cur = _Cursor(batches, int(self._starts[group]))
        self._cursors[group] = cur
        self._cursors.move_to_end(group)
        while len(self._cursors) > self._CURSORS:
            _, old = self._cursors.popitem(last=False)
            self._keep(old)
        return cur

    def row(self, index: int) -> pa.Array:
        """The column's value at global row ``index``, as a one-element list array."""
        group = int(np.searchsorted(self._starts, index, side="right") - 1)
        if index in self._pending:
            self._pending.discard(index)
            self._group_pending[group] -= 1
        # When nothing more is wanted from this row group, its reader and buffers go.
        done = self._group_pending.get(group, 0) == 0
        cell = self._cache.pop(index, None)
        if cell is not None:
            self._cached -= cell.nbytes
            if done:
                self._cursors.pop(group, None)
            return cell
        cur = self._cursor(group, index)
        while cur.batch is None or index >= cur.first + cur.batch.num_rows:
            if cur.batch is not None:
                self._keep(cur)
                cur.first += cur.batch.num_rows
            try:
                cur.batch = next(cur.batches)
            except StopIteration:
                raise WaymoFormatError(
                    f"{self.path}: row {index} is missing from row group {group}"
                ) from None
            self.rows_decoded += cur.batch.num_rows
        cell = cur.batch.column(0).slice(index - cur.first, 1)
        if done:
            self._cursors.pop(group, None)
        return cell

    def close(self) -> None:
        self._cursors.clear()
        self._cache.clear()
        self._pf.close()


# ---------------------------------------------------------------------------- helpers
def _image(cell: pa.Array, path: Path, column: str, shape: tuple[int, ...], ts: int) -> np.ndarray:
    """A one-row list array -> ``shape`` float32 array (a copy)."""
    if cell.null_count:
        raise WaymoFormatError(f"{path}: column {column} is null at timestamp {ts}")
    flat = cell.flatten()
    n = int(np.prod(shape))
    if len(flat) != n:
        raise WaymoFormatError(
            f"{path}: column {column} has {len(flat)} values at timestamp {ts}, shape "
            f"{list(shape)} needs {n}"
        )
    values = flat.to_numpy(zero_copy_only=False)
    return np.array(values, dtype=np.float32).reshape(shape)


def _int_column(path: Path, table: pa.Table, column: str) -> np.ndarray:
    col = table.column(column)
    if col.null_count:
        raise WaymoFormatError(f"{path}: column {column} has null values")
    return np.asarray(col.to_numpy(), dtype=np.int64)


def _float_column(path: Path, table: pa.Table, column: str) -> np.ndarray:
    col = table.column(column)
    if col.null_count:
        raise WaymoFormatError(f"{path}: column {column} has null values")
    return np.asarray(col.to_numpy(), dtype=np.float64)


def _list_rows(path: Path, col: pa.ChunkedArray | pa.Array, name: str) -> list[list[int]]:
    if col.null_count:
        raise WaymoFormatError(f"{path}: column {name} has null values")
    return [[int(v) for v in row] for row in col.to_pylist()]


def _fixed_lists(path: Path, col: pa.ChunkedArray, name: str, width: int) -> np.ndarray:
    """A list column whose every row has ``width`` values -> ``(rows, width)`` float64."""
    arr = col.combine_chunks() if isinstance(col, pa.ChunkedArray) else col
    if arr.null_count:
        raise WaymoFormatError(f"{path}: column {name} has null values")
    lengths = np.asarray(pc.list_value_length(arr).to_numpy(zero_copy_only=False))
    if len(lengths) and (lengths != width).any():
        bad = int(lengths[lengths != width][0])
        raise WaymoFormatError(f"{path}: column {name} has a row of {bad} values, expected {width}")
    values = np.asarray(arr.flatten().to_numpy(zero_copy_only=False), dtype=np.float64)
    return values.reshape(len(arr), width)


def _check_unique(path: Path, stamps: np.ndarray, what: str) -> None:
    uniq, counts = np.unique(stamps, return_counts=True)
    if (counts > 1).any():
        raise WaymoFormatError(
            f"{path}: {what} repeat frame timestamp {int(uniq[counts > 1][0])} "
            f"({KEY_TIMESTAMP} must be unique per frame)"
        )


def _same_timestamps(path_a: Path, a: set[int], path_b: Path, b: set[int]) -> None:
    if a == b:
        return
    only_a, only_b = sorted(a - b), sorted(b - a)
    parts = []
    if only_a:
        parts.append(f"{len(only_a)} frame(s) only in {path_a.parent.name} (first: {only_a[0]})")
    if only_b:
        parts.append(f"{len(only_b)} frame(s) only in {path_b.parent.name} (first: {only_b[0]})")
    raise WaymoFormatError(f"{path_b}: frame timestamps disagree with {path_a}: {'; '.join(parts)}")
