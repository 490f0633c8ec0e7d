"""Simulator throughput on one core: LiDAR frames per second at 64 x 2650 and the traffic
simulation time of a 20 s segment.

Run: ``.venv/bin/python benchmarks/bench_sim.py [--frames N] [--columns W]``.
"""

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from dpocc.sources.sim import SimSource  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=20, help="frames to cast")
    ap.add_argument("--columns", type=int, default=2650)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    src = SimSource(num_segments=1, seed=args.seed, lidar={"columns": args.columns})
    t0 = time.perf_counter()
    seg = src.segment(src.segment_names()[0])
    sim_s = time.perf_counter() - t0
    times, points, objects, prims = [], [], [], []
    ks = np.linspace(0, seg.frames_count - 1, args.frames).astype(int)
    for k in ks:
        t1 = time.perf_counter()
        f, _truth, _scan = seg.frame(int(k), return_truth=True)
        times.append(time.perf_counter() - t1)
        points.append(int((f.range_image[..., 0] > 0).sum()))
        objects.append(len(f.boxes))
    # primitive count of one frame, for context
    fp = seg.frame_pose(int(ks[0]))
    col = seg.ego_state(ks[0] * 0.1 + seg.lidar.col_offset_s)
    _, p = seg._objects(int(ks[0]), fp, col)
    prims.append(len(p))
    t = np.array(times)
    print(
        f"segment {seg.name}: traffic + city + scenery {sim_s:.2f} s "
        f"({len(seg.trajectories)} agents over {seg.frames_count} frames)"
    )
    print(
        f"LiDAR 64 x {args.columns}: {1 / t.mean():.1f} frames/s "
        f"(mean {1000 * t.mean():.0f} ms, min {1000 * t.min():.0f} ms, "
        f"max {1000 * t.max():.0f} ms per frame over {len(t)} frames)"
    )
    print(
        f"per frame: {np.mean(points):.0f} points, {np.mean(objects):.1f} labelled objects, "
        f"{prims[0]} primitives within range"
    )


if __name__ == "__main__":
    main()
