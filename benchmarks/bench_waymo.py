"""Waymo v2 reader throughput on one core: frames per second read from parquet and converted
to points, for 64 x 2650 TOP range images (simulated frames written in the v2 layout first).

Run: ``.venv/bin/python benchmarks/bench_waymo.py [--frames N] [--columns W] [--compression C]``.

Figures (best of ``--repeats`` passes over the segment, one thread everywhere):

* read: ``WaymoSource.frames`` alone (range image + per-pixel pose decoded and copied);
* read + ``Frame.points_vehicle()``: the reference conversion of ``dpocc.sources.frame``
  (per-pixel rotation matrices);
* read + ``RangeImageProjector``: the conversion the eOGM pipeline runs (``dpocc.eogm.rays``,
  one rotation per column), i.e. what ``python -m dpocc.generate source=waymo`` pays.

Target: at least 20 frames/s read and converted.
"""

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pyarrow as pa  # noqa: E402

from dpocc.sources.sim import SimSource  # noqa: E402
from dpocc.sources.waymo import WaymoSource, write_segment_v2  # noqa: E402

TARGET_FPS = 20.0


def passes(src: WaymoSource, name: str, repeats: int, convert) -> tuple[float, int]:
    """Best seconds per frame over ``repeats`` passes, and the points of the last pass."""
    best = float("inf")
    points = 0
    for _ in range(repeats):
        t0 = time.perf_counter()
        n = 0
        points = 0
        for frame in src.frames(name):
            points += convert(frame)
            n += 1
        best = min(best, (time.perf_counter() - t0) / n)
    return best, points // max(n, 1)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=8, help="frames to simulate and write")
    ap.add_argument("--columns", type=int, default=2650)
    ap.add_argument("--beams", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--compression", default="zstd", help="parquet codec of the written files")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    pa.set_cpu_count(1)
    pa.set_io_thread_count(1)

    sim = SimSource(
        num_segments=1,
        seed=args.seed,
        frames_per_segment=args.frames,
        lidar={"columns": args.columns, "beams": args.beams},
    )
    name = sim.segment_names()[0]
    t0 = time.perf_counter()
    frames = list(sim.frames(name))
    sim_s = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        paths = write_segment_v2(frames, tmp, "training", name, compression=args.compression)
        write_s = time.perf_counter() - t0
        del frames
        sizes = {c: Path(p).stat().st_size / 1e6 for c, p in paths.items()}
        src = WaymoSource(tmp)
        t0 = time.perf_counter()
        for _ in range(args.repeats):
            src.reader(name)
        open_s = (time.perf_counter() - t0) / args.repeats

        read_s, _ = passes(src, name, args.repeats, lambda f: 0)
        ref_s, n_pts = passes(src, name, args.repeats, lambda f: len(f.points_vehicle()))
        try:
            from dpocc.eogm.rays import RangeImageProjector
        except ImportError:
            RangeImageProjector = None
        proj_s = None
        if RangeImageProjector is not None:
            cache: dict[str, RangeImageProjector] = {}

            def project(f):
                if "p" not in cache:
                    cache["p"] = RangeImageProjector(f.calibration, *f.range_image.shape[:2])
                rays = cache["p"].project(f.range_image, f.range_image_pose, f.world_from_vehicle)
                return len(rays.x)

            proj_s, _ = passes(src, name, args.repeats, project)

    print(
        f"segment {name}: {args.frames} frames of {args.beams} x {args.columns} "
        f"(simulated in {sim_s:.1f} s), about {n_pts} returns per frame"
    )
    print(
        f"write ({args.compression}): {args.frames / write_s:.1f} frames/s; files "
        + ", ".join(f"{c} {s:.1f} MB" for c, s in sizes.items())
    )
    print(f"open segment (keys, poses, boxes, calibration): {1000 * open_s:.1f} ms")
    rows = [("read", read_s), ("read + Frame.points_vehicle()", ref_s)]
    if proj_s is not None:
        rows.append(("read + RangeImageProjector (eOGM path)", proj_s))
    for label, s in rows:
        fps = 1.0 / s
        mark = "meets" if fps >= TARGET_FPS else "below"
        print(
            f"{label:42s} {fps:6.1f} frames/s ({1000 * s:6.1f} ms/frame; "
            f"{mark} the {TARGET_FPS:.0f} frames/s target)"
        )
    print(f"load average during the run: {' '.join(f'{v:.1f}' for v in os.getloadavg())}")
    if np.isfinite(read_s) and proj_s is not None:
        print(f"conversion share of read + project: {100 * (proj_s - read_s) / proj_s:.0f} %")


if __name__ == "__main__":
    main()
