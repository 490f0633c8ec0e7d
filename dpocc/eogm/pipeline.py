"""From a stream of Frames to eOGMs and dynamic masks (docs/decisions.md, "eOGM generation").

Per frame ``t`` of a segment:

1. rays: the returns in the vehicle frame and, with a range image, the beams without a return;
2. height filter: points with ``z < max_height`` (3.0 m) take part in steps 3-5;
3. ground segmentation (:mod:`dpocc.eogm.ground`);
4. occupied cells: cells holding a non-ground point; free cells from the rays
   (:mod:`dpocc.eogm.measurement`); measurement masses 0.95 / 0.95 / vacuous;
5. moving objects from the boxes of ``t`` and ``t + 1`` (``t - 1`` for the last frame of the
   segment); dynamic mask = occupied cells holding a non-ground point inside an enlarged moving
   box (:mod:`dpocc.eogm.moving`);
6. fusion with the warped, discounted posterior of ``t - 1`` (:mod:`dpocc.eogm.fusion`);
7. output: the posterior with the ego footprint painted ``m(O) = 1``.

The ego footprint is painted on the output only: the filter state keeps what was observed there,
so a moving ego does not leave a trail of occupied mass behind it (the released code feeds the
footprint through the filter, which does; docs/decisions.md, "Ego footprint").
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from dpocc.eogm.config import EogmConfig
from dpocc.eogm.fusion import TemporalFilter
from dpocc.eogm.grid import GridSpec, ego_footprint_mask
from dpocc.eogm.ground import GroundSegmenter
from dpocc.eogm.measurement import RayCaster, measurement_masses
from dpocc.eogm.moving import (
    box_cells,
    moving_boxes,
    parse_thresholds,
    points_in_boxes,
)
from dpocc.eogm.rays import FrameRays, RangeImageProjector, frame_rays
from dpocc.sources.frame import Frame, ObjectType

__all__ = [
    "EogmConfig",
    "EogmPipeline",
    "FrameOutput",
    "SegmentArrays",
    "process_segment",
    "to_float16_masses",
]

_POINTS_BINS = 2048
"""Azimuth bins for frames given as points (no range image to take the column count from)."""


@dataclass
class FrameOutput:
    """Result of one frame.

    Attributes:
        masses: ``(2, H, W)`` float32 fused eOGM with the ego footprint painted.
        mask: ``(H, W)`` bool dynamic mask.
        measurement: ``(2, H, W)`` float32 measurement masses of this frame alone (no ego).
        world_from_vehicle: ``(4, 4)`` float64 pose of the frame (vehicle -> world, metres).
        stats: counts: points, ground points, occupied / free / mask cells, objects and moving
            objects per type name; the moving track ids and the frame's timestamp.
    """

    masses: np.ndarray
    mask: np.ndarray
    measurement: np.ndarray
    world_from_vehicle: np.ndarray
    stats: dict[str, Any]


@dataclass
class SegmentArrays:
    """A processed segment.

    Attributes:
        masses: ``(F, 2, H, W)`` float16 eOGMs (m(O), m(F)), ``m(O) + m(F) <= 1`` exactly.
        mask: ``(F, H, W)`` uint8 dynamic masks (0 / 1).
        timestamps: ``(F,)`` int64 microseconds.
        poses: ``(F, 4, 4)`` float64 world_from_vehicle of each frame (metres).
        stats: per-segment totals (see :func:`process_segment`).
    """

    masses: np.ndarray
    mask: np.ndarray
    timestamps: np.ndarray
    poses: np.ndarray
    stats: dict[str, Any]


def to_float16_masses(masses: np.ndarray) -> np.ndarray:
    """Round masses to float16 keeping them valid: in [0, 1] and ``m(O) + m(F) <= 1``.

    Where nearest rounding pushes the sum above 1, the larger mass is lowered by one float16
    step (enough, as each value moved by at most half a step).

    Args:
        masses: ``(..., 2, H, W)`` floating masses.

    Returns:
        ``(..., 2, H, W)`` float16.
    """
    m = np.clip(np.asarray(masses, dtype=np.float32), 0.0, 1.0).astype(np.float16)
    for _ in range(3):
        o, f = m[..., 0, :, :], m[..., 1, :, :]
        over = (o.astype(np.float32) + f.astype(np.float32)) > 1.0
        if not over.any():
            break
        lower_o = over & (o >= f)
        lower_f = over & ~lower_o
        o[lower_o] = np.nextafter(o[lower_o], np.float16(0))
        f[lower_f] = np.nextafter(f[lower_f], np.float16(0))
    return m


_TYPE_NAMES = [t.name.lower() for t in ObjectType]


class _Clock:
    """Adds the time since the last tick to ``sink[stage]`` (does nothing without a sink)."""

    def __init__(self, sink: dict[str, float] | None) -> None:
        self.sink = sink
        self.t = time.perf_counter() if sink is not None else 0.0

    def tick(self, stage: str) -> None:
        if self.sink is not None:
            now = time.perf_counter()
            self.sink[stage] = self.sink.get(stage, 0.0) + now - self.t
            self.t = now


class EogmPipeline:
    """The per-frame eOGM pipeline with its temporal filter.

    Args:
        grid: the eOGM grid.
        config: pipeline settings.
        profile: accumulate the seconds spent in each stage in :attr:`profile` (``rays``,
            ``height_filter``, ``ground``, ``moving``, ``measurement``, ``fusion``).
    """

    def __init__(
        self, grid: GridSpec, config: EogmConfig | None = None, *, profile: bool = False
    ) -> None:
        self.profile: dict[str, float] | None = {} if profile else None
        self.grid = grid
        self.config = config or EogmConfig()
        self.thresholds = parse_thresholds(self.config.moving_thresholds)
        self.ego = ego_footprint_mask(grid, self.config.ego_footprint)
        self.filter = TemporalFilter(grid, self.config.alpha, self.config.interpolation)
        self._projector: RangeImageProjector | None = None
        self._casters: dict[tuple[float, float, int], RayCaster] = {}
        self._grounds: dict[tuple[float, float], GroundSegmenter] = {}

    def reset(self) -> None:
        """Start a new segment: forget the fused posterior."""
        self.filter.reset()

    def _caster(self, sensor: np.ndarray, n_bins: int) -> RayCaster:
        key = (float(sensor[0]), float(sensor[1]), int(n_bins))
        if key not in self._casters:
            self._casters[key] = RayCaster(self.grid, sensor[:2], n_bins)
        return self._casters[key]

    def _ground(self, sensor: np.ndarray) -> GroundSegmenter:
        key = (float(sensor[0]), float(sensor[1]))
        if key not in self._grounds:
            self._grounds[key] = GroundSegmenter(self.grid, sensor[:2], self.config.ground)
        return self._grounds[key]

    def rays(self, frame: Frame) -> FrameRays:
        """The frame's returns and miss directions (projector cached per calibration)."""
        if frame.points is None:
            beams, columns = frame.range_image.shape[:2]
            if self._projector is None or not self._projector.matches(
                frame.calibration, beams, columns
            ):
                self._projector = RangeImageProjector(frame.calibration, beams, columns)
        return frame_rays(frame, self._projector)

    def measure(
        self, frame: Frame, neighbour: Frame | None = None
    ) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
        """Measurement grid and dynamic mask of one frame (no fusion).

        Args:
            frame: the frame.
            neighbour: the frame used to decide which objects move (normally the next one).

        Returns:
            ``(measurement, mask, stats)``: ``(2, H, W)`` float32 masses without the ego
            footprint, ``(H, W)`` bool mask, counts.
        """
        g = self.grid
        cfg = self.config
        clock = _Clock(self.profile)
        rays = self.rays(frame)
        sensor = rays.sensor
        miss_reach = np.inf if cfg.measurement.miss_range is None else cfg.measurement.miss_range
        ray_reach = np.concatenate([rays.reach, np.full(len(rays.miss_azimuth), miss_reach)])
        clock.tick("rays")

        low = rays.z < cfg.max_height
        x, y, z = rays.x[low], rays.y[low], rays.z[low]
        row, col, inside = g.cell_of(x, y)
        cell = row * g.width + col
        clock.tick("height_filter")
        segmenter = self._ground(sensor)
        if segmenter.grid == g:
            ground = segmenter.segment_cells(z, cell, inside)
        else:
            ground = segmenter.segment(np.stack([x, y, z], axis=1))
        ego_flat = self.ego.ravel()
        obstacle = inside & ~ground.is_ground
        obstacle &= ~ego_flat[cell]
        occupied = np.zeros(g.height * g.width, dtype=bool)
        occupied[cell[obstacle]] = True
        clock.tick("ground")

        boxes = frame.boxes
        if neighbour is not None:
            moving = moving_boxes(
                boxes,
                frame.world_from_vehicle,
                neighbour.boxes,
                neighbour.world_from_vehicle,
                self.thresholds,
            )
        else:
            moving = np.zeros(len(boxes), dtype=bool)
        mask = np.zeros(g.height * g.width, dtype=bool)
        if moving.any():
            # Only obstacle points in cells near a moving box are tested against the boxes.
            near = box_cells(g, boxes, moving, cfg.box_enlarge).ravel()
            cand = np.flatnonzero(obstacle & near[cell])
            if len(cand):
                xyz = np.stack([x[cand], y[cand], z[cand]], axis=1)
                dyn = points_in_boxes(xyz, boxes, moving, cfg.box_enlarge)
                mask[cell[cand[dyn]]] = True
        occupied = occupied.reshape(g.shape)
        mask = mask.reshape(g.shape)
        clock.tick("moving")

        if frame.range_image is not None:
            n_bins = cfg.measurement.azimuth_bins or frame.range_image.shape[1]
        else:
            n_bins = cfg.measurement.azimuth_bins or _POINTS_BINS
        caster = self._caster(sensor, n_bins)
        ray_bin = np.concatenate(
            [caster.bin_of_direction(rays.dir_x, rays.dir_y), caster.bin_of(rays.miss_azimuth)]
        )
        free = caster.free_cells_of_bins(occupied, ray_bin, ray_reach)
        free &= ~self.ego
        meas = measurement_masses(occupied, free, cfg.measurement)
        clock.tick("measurement")

        types = np.clip(boxes.type.astype(np.int64), 0, len(_TYPE_NAMES) - 1)
        stats = {
            "points": len(rays.x),
            "ground_points": int(ground.is_ground.sum()),
            "occupied_cells": int(occupied.sum()),
            "free_cells": int(free.sum()),
            "mask_cells": int(mask.sum()),
            "objects": {n: int(np.sum(types == i)) for i, n in enumerate(_TYPE_NAMES)},
            "moving": {n: int(np.sum(moving & (types == i))) for i, n in enumerate(_TYPE_NAMES)},
            "moving_tracks": [str(t) for t in boxes.track_id[moving]],
            "timestamp_micros": int(frame.timestamp_micros),
        }
        return meas, mask, stats

    def process_frame(self, frame: Frame, neighbour: Frame | None = None) -> FrameOutput:
        """Measure one frame and fuse it into the filter (frames must come in order)."""
        meas, mask, stats = self.measure(frame, neighbour)
        clock = _Clock(self.profile)
        post = self.filter.update(meas, frame.world_from_vehicle)
        out = post.astype(np.float32)
        out[0][self.ego] = self.config.measurement.ego_mass
        out[1][self.ego] = 0.0
        clock.tick("fusion")
        return FrameOutput(
            masses=out,
            mask=mask,
            measurement=meas,
            world_from_vehicle=np.array(frame.world_from_vehicle, dtype=np.float64),
            stats=stats,
        )

    def run(self, frames: Iterable[Frame]) -> Iterator[FrameOutput]:
        """Process a whole segment in order (the filter is reset first).

        Objects are classified against the next frame; the last frame uses the previous one.
        """
        self.reset()
        prev: Frame | None = None
        cur: Frame | None = None
        for nxt in frames:
            if cur is not None:
                yield self.process_frame(cur, nxt)
            prev, cur = cur, nxt
        if cur is not None:
            yield self.process_frame(cur, prev)


def process_segment(
    frames: Iterable[Frame], grid: GridSpec, config: EogmConfig | None = None
) -> SegmentArrays:
    """Run the pipeline over a segment and stack the results.

    Returns:
        :class:`SegmentArrays`; ``stats`` holds ``frames``, ``points``, ``mask_frames`` (frames
        with a non-empty mask), ``mask_cells`` (list, one count per frame), ``object_frames``
        and ``moving_object_frames`` (per type name: objects summed over frames) and
        ``moving_tracks`` (distinct track ids ever moving).

    Raises:
        ValueError: when the segment has no frames or its timestamps do not increase.
    """
    pipe = EogmPipeline(grid, config)
    masses, masks, stamps, poses, mask_cells = [], [], [], [], []
    points = 0
    obj = dict.fromkeys(_TYPE_NAMES, 0)
    mov = dict.fromkeys(_TYPE_NAMES, 0)
    moving_tracks: set[str] = set()
    for out in pipe.run(frames):
        st = out.stats
        if stamps and st["timestamp_micros"] <= stamps[-1]:
            raise ValueError(
                f"frame timestamps must increase within a segment: {st['timestamp_micros']} "
                f"follows {stamps[-1]} (frame {len(stamps)})"
            )
        stamps.append(st["timestamp_micros"])
        masses.append(to_float16_masses(out.masses))
        masks.append(out.mask.astype(np.uint8))
        poses.append(out.world_from_vehicle)
        mask_cells.append(st["mask_cells"])
        points += st["points"]
        moving_tracks.update(st["moving_tracks"])
        for k in _TYPE_NAMES:
            obj[k] += st["objects"][k]
            mov[k] += st["moving"][k]
    if not masses:
        raise ValueError("the segment has no frames")
    return SegmentArrays(
        masses=np.stack(masses),
        mask=np.stack(masks),
        timestamps=np.asarray(stamps, dtype=np.int64),
        poses=np.stack(poses).astype(np.float64),
        stats={
            "frames": len(masses),
            "points": points,
            "mask_frames": int(sum(c > 0 for c in mask_cells)),
            "mask_cells": mask_cells,
            "object_frames": obj,
            "moving_object_frames": mov,
            "moving_tracks": len(moving_tracks),
        },
    )
