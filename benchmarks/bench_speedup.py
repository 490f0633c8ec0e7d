"""A training step of this checkout against an earlier commit's, interleaved in one run.

    git worktree add /tmp/dpocc-421 421f12f
    .venv/bin/python benchmarks/bench_speedup.py --baseline /tmp/dpocc-421
    .venv/bin/python benchmarks/bench_speedup.py --baseline /tmp/dpocc-421 --models mim --grid 32

Each implementation runs in a child process of its own (``PYTHONPATH`` set to its source tree)
that builds the LightningModule exactly as ``python -m dpocc.train`` does (Hydra composition of
``train.yaml`` with ``model=<m> size=<size> stage=<stage>``, ``hydra.utils.instantiate`` of the
``module`` group) with the precision the trainer config resolves to on this machine, then times
one training step at a time (forward, loss, backward, Adam) on the same random batch of valid
masses, ``B x 20 x 2 x H x W``, on one thread. The parent asks the two children for a step in
turn, so a burst of load from another process hits both alike, and prints each side's fastest
and median step, and the median of the per-round ratios (baseline / this checkout: above 1 is
a speed-up).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHILD = r"""
import json, sys, time
import torch
torch.set_num_threads(1)
sys.path.insert(0, sys.argv[6])
from training_step import build_training_step

model, size, stage = sys.argv[1:4]
experiment = sys.argv[7] if len(sys.argv) > 7 else None
step, precision, _ = build_training_step(
    model, size, stage, int(sys.argv[4]), int(sys.argv[5]), experiment
)
step()  # warm-up
print(json.dumps({"precision": precision, "threads": torch.get_num_threads()}), flush=True)
for line in sys.stdin:
    t0 = time.perf_counter()
    step()
    print(time.perf_counter() - t0, flush=True)
"""


def start(src: Path, args: argparse.Namespace, model: str) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(src), OMP_NUM_THREADS="1")
    cmd = [sys.executable, "-c", CHILD, model, args.size, args.stage, str(args.grid)]
    cmd += [str(args.batch), str(Path(__file__).resolve().parent), args.experiment or ""]
    return subprocess.Popen(
        cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env, cwd="/"
    )


def ask(child: subprocess.Popen) -> float:
    child.stdin.write("step\n")
    child.stdin.flush()
    line = child.stdout.readline()
    if not line:
        raise RuntimeError("a benchmark child process died (run it alone to see why)")
    return float(line)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--baseline", type=Path, help="source tree of the old commit")
    p.add_argument("--models", default="double_prong,prednet,predrnnpp,mim")
    p.add_argument("--size", default="demo", help="size preset (dpocc/conf/size)")
    p.add_argument("--stage", default="one_step", help="one_step or recursive")
    p.add_argument("--grid", type=int, default=48, help="grid cells per side")
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--rounds", type=int, default=7)
    p.add_argument(
        "--experiment",
        default="cpu_study",
        help="experiment preset the step is built with ('' for none): cpu_study, demo, ...",
    )
    args = p.parse_args()
    if args.baseline is None:  # make bench runs every script without arguments
        print("bench_speedup: no --baseline given, nothing to compare; e.g.")
        print("  git worktree add /tmp/dpocc-old <commit> && python benchmarks/bench_speedup.py")
        print("  --baseline /tmp/dpocc-old")
        return
    if not (args.baseline / "dpocc" / "__init__.py").is_file():
        p.error(f"--baseline {args.baseline}: not a dpocc source tree (no dpocc/__init__.py)")

    print(
        f"grid {args.grid} x {args.grid}, batch {args.batch}, 20 frames, size={args.size}, "
        f"stage={args.stage}, experiment={args.experiment or None}, one thread; "
        f"baseline {args.baseline}"
    )
    print(f"{'model':14s} {'side':9s} {'precision':10s} {'min s':>7s} {'median s':>9s}")
    for model in args.models.split(","):
        children = {"baseline": start(args.baseline, args, model), "this": start(ROOT, args, model)}
        info = {k: json.loads(c.stdout.readline()) for k, c in children.items()}
        times: dict[str, list[float]] = {k: [] for k in children}
        for _ in range(args.rounds):
            for k, c in children.items():
                times[k].append(ask(c))
        for c in children.values():
            c.stdin.close()
            c.wait()
        for k in children:
            ts = times[k]
            print(
                f"{model:14s} {k:9s} {info[k]['precision']:10s} {min(ts):7.3f} "
                f"{statistics.median(ts):9.3f}"
            )
        ratios = [b / n for b, n in zip(times["baseline"], times["this"], strict=True)]
        print(
            f"{model:14s} speed-up  {statistics.median(ratios):.2f}x (median of per-round ratios)"
        )


if __name__ == "__main__":
    main()
