"""Speed of the evaluation metrics (dpocc.metrics) on CPU, alone and beside one busy process.

    .venv/bin/python benchmarks/bench_metrics.py                  # 1, 2 (fixed) and auto threads
    .venv/bin/python benchmarks/bench_metrics.py --threads auto --alone
    .venv/bin/python benchmarks/bench_metrics.py --size 64 --batch 4 --chunk 8 16 32

Inputs are synthetic but structured p(O) maps: smooth blobs of occupied (p ~ 0.9-1), occluded
(p = 0.5) and free (p ~ 0.0-0.1) cells, as the pignistic transform of eOGMs gives; the
prediction is the target shifted by a few cells, blurred and perturbed. Each case is one call
over a batch of ``--batch x --steps`` frame pairs: the four functional metrics, the
``ImageSimilarity`` class's update and ``score_batch`` (the evaluation's path: masses to p(O),
the four metric classes).

Each thread setting runs in its own process (thread pools and tuners never carry over):

- ``1``, ``2``, ...: torch fixed at that many threads, and the metrics at the same count (the
  ``inherit`` policy of ``dpocc.threads.work_threads``: the behaviour before the metrics chose
  their own count);
- ``auto`` (the default behaviour): torch at every available CPU, and each metric code path
  chooses 1 or that count from its measured speed (``dpocc.threads.work_threads``).

In that process the measurements alternate ``--rounds`` times between alone and beside one
process that keeps a core busy (``yes > /dev/null``, started before and killed after each busy
round); each number is the best over its rounds of ``--repeats`` timed calls (after one
warm-up). The table gives milliseconds per call alone and beside the busy process and their
ratio, busy / alone (1.0x: no slowdown; on 2 cores a slowdown in proportion to the load is
2x).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable

import torch
import torch.nn.functional as F

from dpocc import metrics
from dpocc import threads as threads_mod


def synthetic_pair(
    batch: int, steps: int, h: int, w: int, seed: int = 0
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Target and predicted p(O) grids ``(B, T, H, W)`` float32 and a dynamic mask (bool)."""
    g = torch.Generator().manual_seed(seed)
    n = batch * steps
    coarse = (max(2, h // 8), max(2, w // 8))

    def field() -> torch.Tensor:
        z = torch.rand(n, 1, *coarse, generator=g)
        return F.interpolate(z, size=(h, w), mode="bilinear", align_corners=False)[:, 0]

    occluded = field() > 0.62
    occupied = (field() > 0.7) & ~occluded
    target = torch.rand(n, h, w, generator=g) * 0.1  # free
    target[occluded] = 0.5
    target[occupied] = 0.9 + 0.1 * torch.rand(int(occupied.sum()), generator=g)
    shift = torch.randint(-3, 4, (2,), generator=g).tolist()
    pred = torch.roll(target, shifts=shift, dims=(-2, -1)).unsqueeze(1)
    pred = F.avg_pool2d(pred, 3, stride=1, padding=1, count_include_pad=False)[:, 0]
    pred = (pred + 0.05 * torch.randn(n, h, w, generator=g)).clamp(0.0, 1.0)
    mask = occupied & (field() > 0.5)
    shape = (batch, steps, h, w)
    return target.view(shape), pred.view(shape), mask.view(shape)


def masses_of(p: torch.Tensor) -> torch.Tensor:
    """Masses ``(B, T, 2, H, W)`` whose pignistic p(O) is ``p`` ``(B, T, H, W)``: m(O) = p,
    m(F) = 1 - p."""
    return torch.stack([p, 1.0 - p], dim=2)


def best_seconds(fn: Callable[[], object], repeats: int) -> float:
    """Best wall time in seconds of ``repeats`` calls of ``fn``, after one warm-up call."""
    fn()  # warm-up
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def cases(args: argparse.Namespace) -> tuple[list[tuple[str, Callable[[], object]]], int]:
    """The timed calls and the number of frame pairs each one scores."""
    h = args.height or args.size
    w = args.width or args.size
    target, pred, mask = synthetic_pair(args.batch, args.steps, h, w)
    is_metric = metrics.ImageSimilarity(args.steps)
    metric_set = metrics.metric_set(args.steps)
    m_true, m_pred = masses_of(target), masses_of(pred)

    def is_update() -> None:
        is_metric.update(target, pred)

    def score() -> None:
        metrics.score_batch(m_true, mask, m_pred, metric_set)

    out: list[tuple[str, Callable[[], object]]] = [
        ("occupancy_mse", lambda: metrics.occupancy_mse(target, pred)),
        ("dynamic_mse", lambda: metrics.dynamic_mse(target, pred, mask)),
        ("dynamic_cell_mse", lambda: metrics.dynamic_cell_mse(target, pred, mask)),
        ("image_similarity", lambda: metrics.image_similarity(target, pred)),
        ("ImageSimilarity.update", is_update),
        ("score_batch", score),
    ]
    for chunk in args.chunk or []:
        out.append(
            (f"image_similarity chunk={chunk}", lambda c=chunk: metrics.image_similarity(
                target, pred, chunk=c))
        )  # fmt: skip
    return out, args.batch * args.steps


def _exit_on_sigterm(signum, frame) -> None:
    raise SystemExit(128 + signum)  # runs the finally blocks: the busy process is stopped


def worker(args: argparse.Namespace, setting: str) -> dict:
    """Measure every case in this process under ``setting``; return ms per call per case."""
    if setting == "auto":
        torch.set_num_threads(threads_mod.available_cpus())
        threads_mod.set_work_thread_policy("auto")
    else:
        torch.set_num_threads(int(setting))
        threads_mod.set_work_thread_policy("inherit")
    timed, frames = cases(args)
    conditions = ["alone"] if args.alone else ["alone", "busy"]
    best: dict[str, dict[str, float]] = {c: {} for c in conditions}
    for _ in range(args.rounds):
        for cond in conditions:
            hog = subprocess.Popen(["yes"], stdout=subprocess.DEVNULL) if cond == "busy" else None
            try:
                if hog is not None:
                    time.sleep(0.2)  # let it take its core
                for name, fn in timed:
                    sec = best_seconds(fn, args.repeats)
                    best[cond][name] = min(sec, best[cond].get(name, float("inf")))
            finally:
                if hog is not None:
                    hog.kill()
                    hog.wait()
    chosen = {kind: t.threads for (kind, _), t in threads_mod._work_tuners.items()}
    return {
        "setting": setting,
        "torch_threads": torch.get_num_threads(),
        "frames": frames,
        "ms": {c: {k: v * 1e3 for k, v in d.items()} for c, d in best.items()},
        "chosen_threads": chosen,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=128, help="grid side H = W in cells")
    ap.add_argument("--height", type=int, help="grid height (overrides --size)")
    ap.add_argument("--width", type=int, help="grid width (overrides --size)")
    ap.add_argument("--batch", type=int, default=16, help="sequences per batch B")
    ap.add_argument("--steps", type=int, default=15, help="predicted steps T per sequence")
    ap.add_argument("--repeats", type=int, default=3, help="timed calls per round; best kept")
    ap.add_argument("--rounds", type=int, default=2, help="alternations alone / busy")
    ap.add_argument("--chunk", type=int, nargs="*", help="also time image_similarity chunks")
    ap.add_argument(
        "--threads",
        nargs="+",
        default=["1", "2", "auto"],
        help="settings, each in its own process: thread counts (fixed, metrics too) and auto",
    )
    ap.add_argument("--alone", action="store_true", help="no busy process")
    ap.add_argument("--json", help="also write the results to this JSON file")
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    for name in ("size", "batch", "steps", "repeats", "rounds"):
        if getattr(args, name) < 1:
            ap.error(f"--{name} must be >= 1, got {getattr(args, name)}")
    for s in args.threads:
        if s != "auto" and not (s.isdigit() and int(s) >= 1):
            ap.error(f"--threads takes 'auto' or counts >= 1, got {s!r}")
    signal.signal(signal.SIGTERM, _exit_on_sigterm)
    if args.worker is not None:
        print(json.dumps(worker(args, args.worker)))
        return
    h = args.height or args.size
    w = args.width or args.size
    print(
        f"dpocc.metrics, {h}x{w} grids, one call = batch {args.batch} x {args.steps} steps = "
        f"{args.batch * args.steps} frame pairs; {threads_mod.available_cpus()} CPUs, load "
        f"{os.getloadavg()[0]:.2f}; best of {args.rounds} rounds x {args.repeats} calls"
    )
    print("ms: milliseconds per call; busy: beside one `yes > /dev/null`; ratio: busy / alone")
    forward = [f"--size={args.size}", f"--batch={args.batch}", f"--steps={args.steps}"]
    forward += [f"--repeats={args.repeats}", f"--rounds={args.rounds}"]
    forward += [f"--height={h}", f"--width={w}", *(["--alone"] if args.alone else [])]
    forward += ["--chunk", *map(str, args.chunk)] if args.chunk else []
    results = []
    for setting in args.threads:
        cmd = [sys.executable, __file__, *forward, "--worker", setting]
        out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
        results.append(json.loads(out.strip().splitlines()[-1]))
    print()
    print("| metric | threads | alone ms | busy ms | ratio | frame pairs/s alone |")
    print("|---|---|---|---|---|---|")
    names = list(results[0]["ms"]["alone"])
    for name in names:
        for r in results:
            alone = r["ms"]["alone"][name]
            busy = r["ms"].get("busy", {}).get(name)
            cols = f"{busy:.2f} | {busy / alone:.2f}x" if busy is not None else " | "
            rate = r["frames"] / (alone / 1e3)
            print(f"| {name} | {r['setting']} | {alone:.2f} | {cols} | {rate:.0f} |")
    for r in results:
        if r["chosen_threads"]:
            print(f"auto: threads each code path ended on: {r['chosen_threads']}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh, indent=2)
    is_metric = metrics.ImageSimilarity(args.steps)
    target, pred, _ = synthetic_pair(args.batch, args.steps, h, w)
    is_metric.update(target, pred)
    print(f"(IS of the synthetic pairs: mean {is_metric.compute()['mean'].item():.3f} cells)")


if __name__ == "__main__":
    main()
