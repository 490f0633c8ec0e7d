"""Milliseconds per frame of each eOGM pipeline stage, on one core.

Frames of a Waymo-like 64 x 2650 range image (about 150k returns) are turned into a 128 x 128
eOGM. The frames come from the simulator (``--source sim``, default; per-pixel poses, as Waymo)
or from the toy street of dpocc.eogm.toy (``--source toy``; ``--rolling-shutter`` adds per-pixel
poses). They are made first; only the pipeline is timed. Threads are limited to 1.

    python benchmarks/bench_eogm.py [--source sim|toy] [--frames 20] [--rolling-shutter]

Target: under 30 ms for the whole per-frame pipeline; the authors' numpy code takes about 3.1 s
per frame on this machine (docs/decisions.md, "Reference timings").
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402

import torch  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402

from dpocc.conf import CONF_DIR  # noqa: E402
from dpocc.eogm import EogmPipeline, GridSpec  # noqa: E402
from dpocc.eogm.toy import ToySource  # noqa: E402

STAGES = ("rays", "height_filter", "ground", "moving", "measurement", "fusion")
AUTHORS_MS = 3100.0  # docs/decisions.md, "Reference timings"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=20, help="frames of the segment to time")
    ap.add_argument("--repeats", type=int, default=3, help="passes over the frames")
    ap.add_argument("--source", choices=["sim", "toy"], default="sim")
    ap.add_argument(
        "--rolling-shutter", action="store_true", help="toy: per-pixel poses (range_image_pose)"
    )
    args = ap.parse_args()
    torch.set_num_threads(1)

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
    render_s = time.perf_counter() - t0
    shape = frames[0].range_image.shape[:2]
    poses = "per-pixel poses" if frames[0].range_image_pose is not None else "one pose per frame"
    grid = GridSpec.from_config(OmegaConf.load(CONF_DIR / "grid" / "paper.yaml"))  # the paper's
    pipe = EogmPipeline(grid)
    pipe.process_frame(frames[0], frames[1])  # builds the per-sensor caches (timed separately)
    t0 = time.perf_counter()
    EogmPipeline(grid).measure(frames[0], frames[1])
    setup_ms = 1e3 * (time.perf_counter() - t0)

    totals: list[float] = []
    per_stage: dict[str, list[float]] = {s: [] for s in STAGES}
    points = []
    for _ in range(args.repeats):
        pipe = EogmPipeline(grid, profile=True)
        pipe.process_frame(frames[0], frames[1])  # warm caches, not timed
        pipe.reset()
        for k in range(args.frames):
            pipe.profile.clear()
            t0 = time.perf_counter()
            out = pipe.process_frame(frames[k], frames[k + 1])
            totals.append(1e3 * (time.perf_counter() - t0))
            for s in STAGES:
                per_stage[s].append(1e3 * pipe.profile.get(s, 0.0))
            points.append(out.stats["points"])

    print(
        f"eOGM pipeline, 1 thread: {args.source} frames, {shape[0]} x {shape[1]} range image "
        f"({poses}), {statistics.mean(points) / 1e3:.0f}k returns per frame, "
        f"128 x 128 grid at 1/3 m"
    )
    print(
        f"  {args.frames} frames x {args.repeats} passes "
        f"(making the frames took {render_s:.1f} s, not timed)"
    )
    print(f"  {'stage':<16}{'median ms':>10}{'mean ms':>10}")
    for s in STAGES:
        v = per_stage[s]
        print(f"  {s:<16}{statistics.median(v):>10.2f}{statistics.mean(v):>10.2f}")
    med = statistics.median(totals)
    print(f"  {'total':<16}{med:>10.2f}{statistics.mean(totals):>10.2f}")
    print(f"  first-frame setup of the ray / ring caches: {setup_ms:.0f} ms (once per sensor)")
    verdict = "meets" if med < 30.0 else "misses"
    print(
        f"  target 30 ms: {verdict} it; {AUTHORS_MS / med:.0f}x faster than the authors' "
        f"~{AUTHORS_MS / 1e3:.1f} s per frame (docs/decisions.md, 'Reference timings')"
    )


if __name__ == "__main__":
    main()
