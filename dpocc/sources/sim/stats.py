"""Statistics of simulated segments.

``python -m dpocc.sources.sim.stats`` simulates a default segment (seed 0, 200 frames, 2650
columns) and prints points per frame, labelled and moving objects per class (moving: the
thresholds of docs/decisions.md, "Moving objects", between consecutive frames), the fraction of
frames with at least one moving object, the ego's speed profile and the time taken.
"""

from __future__ import annotations

import argparse
import time
from collections import Counter

import numpy as np

from dpocc.sources.frame import ObjectType

__all__ = ["main", "segment_stats"]

CLASSES = (ObjectType.VEHICLE, ObjectType.PEDESTRIAN, ObjectType.CYCLIST, ObjectType.SIGN)


def segment_stats(seg, frames: int | None = None) -> dict:
    """Statistics of the first ``frames`` frames of a :class:`SimSegment` (all by default)."""
    from dpocc.sources.sim.labels import moving_flags

    n = seg.frames_count if frames is None else min(frames, seg.frames_count)
    points, boxes = [], []
    moving = {c: [] for c in CLASSES}
    labelled = {c: [] for c in CLASSES}
    moving_tracks = {c: set() for c in CLASSES}
    any_moving = []
    prev = None
    t0 = time.perf_counter()
    for k in range(n):
        f = seg.frame(k)
        points.append(int((f.range_image[..., 0] > 0).sum()))
        boxes.append(len(f.boxes))
        mv = moving_flags(prev, f)
        for c in CLASSES:
            sel = f.boxes.type == int(c)
            labelled[c].append(int(sel.sum()))
            moving[c].append(int((mv & sel).sum()))
            moving_tracks[c].update(f.boxes.track_id[mv & sel].tolist())
        if k > 0:
            any_moving.append(bool(mv.any()))
        prev = f
    cast_s = time.perf_counter() - t0
    ego = seg.ego
    v = ego.v[seg.warmup_steps : seg.warmup_steps + n]
    return {
        "frames": n,
        "points_mean": float(np.mean(points)),
        "points_min": int(np.min(points)),
        "points_max": int(np.max(points)),
        "boxes_mean": float(np.mean(boxes)),
        "labelled_mean": {c.name: float(np.mean(labelled[c])) for c in CLASSES},
        "moving_mean": {c.name: float(np.mean(moving[c])) for c in CLASSES},
        "moving_max": {c.name: int(np.max(moving[c])) for c in CLASSES},
        "moving_tracks": {c.name: len(moving_tracks[c]) for c in CLASSES},
        "frac_frames_moving": float(np.mean(any_moving)) if any_moving else 0.0,
        "ego_speed_mean": float(np.mean(v)),
        "ego_speed_max": float(np.max(v)),
        "ego_frac_stopped": float(np.mean(v < 0.1)),
        "agents_total": Counter(tr.agent.cls for tr in seg.trajectories),
        "cast_s_per_frame": cast_s / max(n, 1),
    }


def main(argv=None) -> None:
    from dpocc.sources.sim.source import SimSource

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--segments", type=int, default=1)
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--columns", type=int, default=2650)
    args = ap.parse_args(argv)
    src = SimSource(
        num_segments=args.segments,
        seed=args.seed,
        frames_per_segment=args.frames,
        lidar={"columns": args.columns},
    )
    for name in src.segment_names():
        t0 = time.perf_counter()
        seg = src.segment(name)
        sim_s = time.perf_counter() - t0
        st = segment_stats(seg)
        print(f"== {name}: {st['frames']} frames, {args.columns} columns")
        print(
            f"  points/frame: mean {st['points_mean']:.0f}, min {st['points_min']}, "
            f"max {st['points_max']} (Waymo TOP: about 150k at 2650 columns)"
        )
        print(
            f"  labelled boxes/frame: {st['boxes_mean']:.1f}  by class (mean): "
            + ", ".join(f"{k.lower()} {v:.1f}" for k, v in st["labelled_mean"].items())
        )
        print(
            "  moving per frame (mean / max), distinct moving tracks: "
            + ", ".join(
                f"{k.lower()} {st['moving_mean'][k]:.2f} / {st['moving_max'][k]} "
                f"/ {st['moving_tracks'][k]}"
                for k in ("VEHICLE", "PEDESTRIAN", "CYCLIST")
            )
        )
        print(f"  frames with >= 1 moving object: {100 * st['frac_frames_moving']:.1f}%")
        print(
            f"  ego speed: mean {st['ego_speed_mean']:.1f} m/s, max {st['ego_speed_max']:.1f}"
            f" m/s, stopped {100 * st['ego_frac_stopped']:.0f}% of frames"
        )
        print(f"  agents simulated: {dict(st['agents_total'])}")
        print(
            f"  time: simulation {sim_s:.2f} s, LiDAR {st['cast_s_per_frame'] * 1000:.0f} ms/frame"
        )


if __name__ == "__main__":
    main()
