"""Milliseconds per frame of each eOGM pipeline stage, on one core, optionally against a previous
implementation measured in the same run.

Frames of a Waymo-like 64 x 2650 range image (about 150k returns) are turned into a 128 x 128
eOGM (the paper's grid, dpocc/conf/grid/paper.yaml). The frames come from the simulator
(``--source sim``, default; per-pixel poses, as Waymo) or from the toy street of dpocc.eogm.toy
(``--source toy``; ``--rolling-shutter`` adds per-pixel poses). They are made first, once, by
this checkout; only the pipeline is timed. Threads are limited to 1.

    python benchmarks/bench_eogm.py [--source sim|toy] [--frames 20] [--repeats 3]
        [--rolling-shutter] [--baseline-src DIR]

``--baseline-src DIR`` times the pipeline of the ``dpocc`` package in ``DIR`` too (a checkout of
an earlier commit, e.g. ``git worktree add /tmp/old 421f12f``) on the same frames, repeat by
repeat in alternation with this checkout's, each repeat in a fresh process; the ratio of the
medians is printed.

Target: at most 10 ms for the whole per-frame pipeline; the authors' numpy code takes about
3.1 s per frame on this machine (docs/decisions.md, "Reference timings").
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import pickle  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

HERE = Path(__file__).resolve().parents[1]
STAGES = ("rays", "height_filter", "ground", "moving", "measurement", "fusion")
AUTHORS_MS = 3100.0  # docs/decisions.md, "Reference timings"
TARGET_MS = 10.0


def make_frames(args) -> tuple[list, float]:
    """``args.frames + 1`` consecutive frames and the seconds it took to make them."""
    from dpocc.eogm.toy import ToySource

    t0 = time.perf_counter()
    n = args.frames + 1
    if args.source == "sim":
        from dpocc.sources.sim import SimSource

        sim = SimSource(num_segments=1, frames_per_segment=n)
        frames = list(sim.frames(sim.segment_names()[0]))
    else:
        src = ToySource(num_segments=1, frames_per_segment=n, beams=64, columns=2650)
        scene = src.scene(src.segment_names()[0])
        scene.rolling_shutter = args.rolling_shutter
        frames = list(scene.frames(n))
    return frames, time.perf_counter() - t0


def measure(src: Path, frames_file: Path) -> dict:
    """One repeat, in this process, with the ``dpocc`` package of ``src``: ms per frame of each
    stage and in all, over every frame of ``frames_file`` (a pickled list; frame ``k`` is
    classified against ``k + 1``), after one untimed frame that builds the caches."""
    sys.path.insert(0, str(src))
    import torch
    from omegaconf import OmegaConf

    import dpocc
    from dpocc.conf import CONF_DIR
    from dpocc.eogm import EogmPipeline, GridSpec

    if not Path(dpocc.__file__).resolve().is_relative_to(src.resolve()):
        raise SystemExit(f"imported {dpocc.__file__}, not the package in {src}")
    torch.set_num_threads(1)
    with open(frames_file, "rb") as f:
        frames = pickle.load(f)
    grid = GridSpec.from_config(OmegaConf.load(CONF_DIR / "grid" / "paper.yaml"))
    t0 = time.perf_counter()
    EogmPipeline(grid).measure(frames[0], frames[1])
    setup_ms = 1e3 * (time.perf_counter() - t0)
    pipe = EogmPipeline(grid, profile=True)
    pipe.process_frame(frames[0], frames[1])  # warm caches, not timed
    pipe.reset()
    totals, stages, points = [], {s: [] for s in STAGES}, []
    for k in range(len(frames) - 1):
        pipe.profile.clear()
        t0 = time.perf_counter()
        out = pipe.process_frame(frames[k], frames[k + 1])
        totals.append(1e3 * (time.perf_counter() - t0))
        for s in STAGES:
            stages[s].append(1e3 * pipe.profile.get(s, 0.0))
        points.append(out.stats["points"])
    return {"total": totals, "stages": stages, "points": points, "setup_ms": setup_ms}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=20, help="frames of the segment to time")
    ap.add_argument("--repeats", type=int, default=3, help="fresh processes per implementation")
    ap.add_argument("--source", choices=["sim", "toy"], default="sim")
    ap.add_argument(
        "--rolling-shutter", action="store_true", help="toy: per-pixel poses (range_image_pose)"
    )
    ap.add_argument("--baseline-src", type=Path, help="source tree of the implementation to beat")
    ap.add_argument("--worker", nargs=2, type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker is not None:
        print(json.dumps(measure(*args.worker)))
        return
    frames, render_s = make_frames(args)
    shape = frames[0].range_image.shape[:2]
    poses = "per-pixel poses" if frames[0].range_image_pose is not None else "one pose per frame"
    trees = {"this": HERE}
    if args.baseline_src is not None:
        trees["baseline"] = args.baseline_src
    runs: dict[str, list[dict]] = {name: [] for name in trees}
    with tempfile.TemporaryDirectory() as tmp:
        frames_file = Path(tmp) / "frames.pkl"
        with open(frames_file, "wb") as f:
            pickle.dump(frames, f)
        for _ in range(args.repeats):
            for name, src in trees.items():  # alternate, so both see the same machine load
                cmd = [sys.executable, __file__, "--worker", str(src), str(frames_file)]
                out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
                runs[name].append(json.loads(out.strip().splitlines()[-1]))

    pts = statistics.mean(runs["this"][0]["points"])
    print(
        f"eOGM pipeline, 1 thread: {args.source} frames, {shape[0]} x {shape[1]} range image "
        f"({poses}), {pts / 1e3:.0f}k returns per frame, 128 x 128 grid at 1/3 m"
    )
    print(
        f"  {args.frames} frames x {args.repeats} repeats per implementation, alternating "
        f"(making the frames took {render_s:.1f} s, not timed)"
    )
    medians: dict[str, dict[str, float]] = {}
    for name in trees:
        rs = runs[name]
        medians[name] = {
            s: statistics.median(v for r in rs for v in r["stages"][s]) for s in STAGES
        }
        medians[name]["total"] = statistics.median(v for r in rs for v in r["total"])
        medians[name]["min"] = min(v for r in rs for v in r["total"])
    names = list(trees)
    print(f"  {'median ms':<16}" + "".join(f"{n:>12}" for n in names))
    for s in (*STAGES, "total"):
        print(f"  {s:<16}" + "".join(f"{medians[n][s]:>12.2f}" for n in names))
    print(f"  {'total, min':<16}" + "".join(f"{medians[n]['min']:>12.2f}" for n in names))
    for name, src in trees.items():
        setup = statistics.median(r["setup_ms"] for r in runs[name])
        print(f"  {name}: {src}; first-frame setup of the ray / ring caches {setup:.0f} ms")
    if "baseline" in medians:
        b, t = medians["baseline"], medians["this"]
        print(
            f"  speed-up (baseline / this): median {b['total'] / t['total']:.2f}x, "
            f"min {b['min'] / t['min']:.2f}x"
        )
    med = medians["this"]["total"]
    verdict = "meets" if med <= TARGET_MS else "misses"
    print(
        f"  target {TARGET_MS:.0f} ms: {verdict} it; {AUTHORS_MS / med:.0f}x faster than the "
        f"authors' ~{AUTHORS_MS / 1e3:.1f} s per frame (docs/decisions.md, 'Reference timings')"
    )


if __name__ == "__main__":
    main()
