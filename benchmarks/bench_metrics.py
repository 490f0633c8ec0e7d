"""Throughput of the evaluation metrics (dpocc.metrics) on CPU: frame pairs per second.

Inputs are synthetic but structured p(O) maps: smooth blobs of occupied (p ~ 0.9-1), occluded
(p = 0.5) and free (p ~ 0.0-0.1) cells, as the pignistic transform of eOGMs gives; the
prediction is the target shifted by a few cells, blurred and perturbed. One line per metric,
the best of ``--repeats`` runs over one batch of ``--batch x --steps`` frame pairs.

    .venv/bin/python benchmarks/bench_metrics.py [--size 128] [--batch 16] [--steps 15]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import torch
import torch.nn.functional as F

from dpocc import metrics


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


def best_seconds(fn: Callable[[], object], repeats: int) -> float:
    fn()  # warm-up
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=128, help="grid side H = W in cells")
    ap.add_argument("--height", type=int, help="grid height (overrides --size)")
    ap.add_argument("--width", type=int, help="grid width (overrides --size)")
    ap.add_argument("--batch", type=int, default=16, help="sequences per batch B")
    ap.add_argument("--steps", type=int, default=15, help="predicted steps T per sequence")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs; the best is reported")
    ap.add_argument("--chunk", type=int, nargs="*", help="also time image_similarity chunks")
    ap.add_argument("--threads", type=int, help="torch intra-op threads (default: torch's)")
    args = ap.parse_args()
    for name in ("size", "batch", "steps", "repeats"):
        if getattr(args, name) < 1:
            ap.error(f"--{name} must be >= 1, got {getattr(args, name)}")
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    h = args.height or args.size
    w = args.width or args.size
    target, pred, mask = synthetic_pair(args.batch, args.steps, h, w)
    frames = args.batch * args.steps
    print(
        f"dpocc.metrics on {torch.get_num_threads()} CPU threads, {h}x{w} grids, "
        f"batch {args.batch} x {args.steps} steps = {frames} frame pairs, best of {args.repeats}"
    )

    is_metric = metrics.ImageSimilarity(args.steps)

    def is_update() -> None:
        is_metric.update(target, pred)

    cases: list[tuple[str, Callable[[], object]]] = [
        ("occupancy_mse", lambda: metrics.occupancy_mse(target, pred)),
        ("dynamic_mse", lambda: metrics.dynamic_mse(target, pred, mask)),
        ("dynamic_cell_mse", lambda: metrics.dynamic_cell_mse(target, pred, mask)),
        ("image_similarity", lambda: metrics.image_similarity(target, pred)),
        ("ImageSimilarity.update", is_update),
    ]
    for chunk in args.chunk or []:
        cases.append(
            (f"image_similarity chunk={chunk}", lambda c=chunk: metrics.image_similarity(
                target, pred, chunk=c))
        )  # fmt: skip
    for name, fn in cases:
        sec = best_seconds(fn, args.repeats)
        print(
            f"{name:30s} {h}x{w}  {frames} frames  {sec * 1e3:8.2f} ms  "
            f"{frames / sec:10.0f} frame pairs/s"
        )
    res = is_metric.compute()
    print(f"(IS of the synthetic pairs: mean {res['mean'].item():.3f} cells)")


if __name__ == "__main__":
    main()
