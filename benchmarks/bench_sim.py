"""Simulator throughput on one core: milliseconds per frame of a generated segment (its traffic,
city and scenery spread over its frames, plus casting the 64 x 2650 LiDAR frame), optionally
against a previous implementation measured in the same run.

Run: ``.venv/bin/python benchmarks/bench_sim.py [--frames N] [--columns W] [--repeats R]
[--baseline-src DIR]``.

``--baseline-src DIR`` times the ``dpocc`` package found in ``DIR`` as well (a checkout of an
earlier commit, e.g. ``git worktree add /tmp/old 421f12f``), repeat by repeat in alternation
with this checkout's, each repeat in a fresh process; the ratio of the minima is printed.
Threads are limited to 1.
"""

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

HERE = Path(__file__).resolve().parents[1]


def measure(src: Path, frames: int, columns: int, seed: int) -> dict:
    """One repeat, in this process, with the ``dpocc`` package of ``src``: seconds to simulate
    the segment (traffic, city, scenery) and per cast frame; counts for context."""
    sys.path.insert(0, str(src))
    import numpy as np

    import dpocc
    from dpocc.sources.sim import SimSource

    if not Path(dpocc.__file__).resolve().is_relative_to(src.resolve()):
        raise SystemExit(f"imported {dpocc.__file__}, not the package in {src}")
    source = SimSource(num_segments=1, seed=seed, lidar={"columns": columns})
    t0, c0 = time.perf_counter(), time.process_time()
    seg = source.segment(source.segment_names()[0])
    segment_s = {"wall": time.perf_counter() - t0, "cpu": time.process_time() - c0}
    times, cpu, points, objects = [], [], [], []
    for k in np.linspace(0, seg.frames_count - 1, frames).astype(int):
        t1, c1 = time.perf_counter(), time.process_time()
        f = seg.frame(int(k))
        times.append(time.perf_counter() - t1)
        cpu.append(time.process_time() - c1)
        points.append(int((f.range_image[..., 0] > 0).sum()))
        objects.append(len(f.boxes))
    return {
        "segment_s": segment_s,
        "frame_s": {"wall": times, "cpu": cpu},
        "frames_per_segment": seg.frames_count,
        "agents": len(seg.trajectories),
        "points": float(np.mean(points)),
        "objects": float(np.mean(objects)),
    }


def run_repeat(src: Path, args) -> dict:
    """One repeat in a fresh process (so no import or cache is shared between trees)."""
    cmd = [sys.executable, __file__, "--worker", str(src)]
    cmd += ["--frames", str(args.frames), "--columns", str(args.columns), "--seed", str(args.seed)]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def per_frame_ms(r: dict, clock: str) -> tuple[float, float, float]:
    """(traffic share, cast, total) ms per frame of a repeat on ``clock`` (``wall`` or ``cpu``,
    the process's CPU time): the segment's simulation over its frames plus the mean frame."""
    traffic = 1e3 * r["segment_s"][clock] / r["frames_per_segment"]
    cast = 1e3 * statistics.mean(r["frame_s"][clock])
    return traffic, cast, traffic + cast


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=20, help="frames to cast per repeat")
    ap.add_argument("--columns", type=int, default=2650)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=3, help="fresh processes per implementation")
    ap.add_argument("--baseline-src", type=Path, help="source tree of the implementation to beat")
    ap.add_argument("--worker", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker is not None:
        print(json.dumps(measure(args.worker, args.frames, args.columns, args.seed)))
        return
    trees = {"this": HERE}
    if args.baseline_src is not None:
        trees["baseline"] = args.baseline_src
    results: dict[str, list[dict]] = {name: [] for name in trees}
    for _ in range(args.repeats):
        for name, src in trees.items():  # alternate, so both see the same machine load
            results[name].append(run_repeat(src, args))
    first = results["this"][0]
    print(
        f"simulator, 1 thread, 64 x {args.columns} LiDAR, seed {args.seed}: "
        f"{first['agents']} agents over {first['frames_per_segment']} frames, "
        f"{first['points']:.0f} returns and {first['objects']:.1f} labelled objects per frame; "
        f"{args.frames} frames cast per repeat, {args.repeats} repeats"
    )
    for name, src in trees.items():
        print(f"  {name}: {src}")
    for clock in ("wall", "cpu"):
        head = f"ms per frame, {clock}"
        print(f"  {head:<24}{'traffic etc.':>14}{'LiDAR frame':>14}{'total':>10}")
        best = {}
        for name in trees:
            rows = [per_frame_ms(r, clock) for r in results[name]]
            for label, pick in (("min", min), ("median", statistics.median)):
                v = [pick(col) for col in zip(*rows, strict=True)]
                print(f"  {name + ' ' + label:<24}{v[0]:>14.1f}{v[1]:>14.1f}{v[2]:>10.1f}")
            best[name] = [min(col) for col in zip(*rows, strict=True)]
        if "baseline" in best:
            ratio = [b / t for b, t in zip(best["baseline"], best["this"], strict=True)]
            print(
                f"  speed-up ({clock}, baseline min / this min): traffic etc. {ratio[0]:.2f}x, "
                f"LiDAR frame {ratio[1]:.2f}x, total {ratio[2]:.2f}x"
            )


if __name__ == "__main__":
    main()
