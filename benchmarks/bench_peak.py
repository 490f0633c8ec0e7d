"""This machine's peak on one core, and what each network's training step reaches of it.

    .venv/bin/python benchmarks/bench_peak.py             # the demo's 32 x 32, the study's 48 x 48
    .venv/bin/python benchmarks/bench_peak.py --size 128  # and the paper's 128 x 128 (slow)

Peak, one thread: an fp32 ``2048^3`` matrix product, a well-shaped channels-last 3 x 3
convolution (batch 8, 64 -> 64 channels, 64 x 64, forward), and the same two in bf16 where the
CPU multiplies bf16 natively (``dpocc.precision.cpu_bf16_flags``); a memory copy for bandwidth.

Then, for each network, one training step (forward, loss, backward, Adam; batch 4, 20 frames,
stage 1) with the settings a run uses by default on this machine (``size=demo`` for the 32 and
48 grids, ``size=paper`` for 128; the precision ``trainer.precision: auto`` resolves to): its
FLOPs (``torch.utils.flop_counter``: convolutions and matrix products, forward and backward),
fastest step time, GFLOP/s and the fraction of the peak of its precision (the convolution
peak), and the share of the step's time spent inside convolutions (forward and backward, from
``torch.profiler``; profiling slows the small operations more, so the share is a lower bound):
``1 / share`` bounds what fusing everything else could gain. The machine is shared: every figure
is the fastest of several repeats.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch
import torch.nn.functional as F
from torch.utils.flop_counter import FlopCounterMode

sys.path.insert(0, str(Path(__file__).resolve().parent))

from training_step import build_training_step

from dpocc.cost import cpu_name
from dpocc.precision import cpu_bf16_flags

MODELS = ("double_prong", "prednet", "predrnnpp", "mim", "simvp", "tau")


def fastest(fn, repeats: int) -> float:
    """The fastest of ``repeats`` calls of ``fn`` after one warm-up, in seconds."""
    fn()
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def peaks(repeats: int) -> dict[str, float]:
    """GFLOP/s of the reference kernels (and GB/s of a copy), one thread."""
    out = {}
    dtypes = [torch.float32] + ([torch.bfloat16] if cpu_bf16_flags() else [])
    for dt in dtypes:
        tag = "fp32" if dt == torch.float32 else "bf16"
        a = torch.randn(2048, 2048, dtype=dt)
        b = torch.randn(2048, 2048, dtype=dt)
        out[f"gemm {tag}"] = 2 * 2048**3 / fastest(lambda a=a, b=b: a @ b, repeats) / 1e9
        x = torch.randn(8, 64, 64, 64, dtype=dt).contiguous(memory_format=torch.channels_last)
        w = torch.randn(64, 64, 3, 3, dtype=dt).contiguous(memory_format=torch.channels_last)
        flops = 2 * 8 * 64 * 64 * 64 * 64 * 9
        out[f"conv {tag}"] = (
            flops / fastest(lambda x=x, w=w: F.conv2d(x, w, padding=1), repeats) / 1e9
        )
    src = torch.empty(64 * 2**20, dtype=torch.uint8)
    dst = torch.empty_like(src)
    out["copy GB/s"] = 2 * src.numel() / fastest(lambda: dst.copy_(src), repeats) / 1e9
    return out


CONV_KERNELS = ("aten::mkldnn_convolution", "aten::convolution_backward", "aten::_slow_conv2d")


def conv_share(step) -> float:
    """Fraction of one step's self CPU time in convolution kernels (forward and backward)."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        step()
    events = prof.key_averages()
    total = sum(e.self_cpu_time_total for e in events)
    conv = sum(e.self_cpu_time_total for e in events if e.key.startswith(CONV_KERNELS))
    return conv / total if total else float("nan")


def step_flops(step) -> int:
    with FlopCounterMode(display=False) as counter:
        step()
    return counter.get_total_flops()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--size", type=int, action="append", help="grid side(s): 32, 48, 128")
    p.add_argument("--models", default=",".join(MODELS))
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--repeats", type=int, default=5)
    args = p.parse_args()
    sizes = args.size or [32, 48]
    if args.size and 128 in args.size and len(args.size) == 1:
        sizes = [32, 48, 128]
    torch.set_num_threads(1)

    flags = cpu_bf16_flags()
    print(f"CPU: {cpu_name()}; {torch.backends.cpu.get_cpu_capability()}; bf16 flags: {flags}")
    print(f"torch {torch.__version__}, one thread\n")
    peak = peaks(args.repeats)
    for k, v in peak.items():
        unit = "" if "GB/s" in k else " GFLOP/s"
        print(f"  peak {k:10s} {v:8.1f}{unit}")
    print()
    print(
        f"{'model':13s} {'grid':>5s} {'size':6s} {'precision':10s} {'GFLOP/step':>11s} "
        f"{'s/step':>7s} {'GFLOP/s':>8s} {'of peak':>8s} {'in conv':>8s}"
    )
    for grid in sizes:
        size = "paper" if grid >= 128 else "demo"
        for model in args.models.split(","):
            step, precision, _ = build_training_step(model, size, "one_step", grid, args.batch)
            flops = step_flops(step)
            seconds = fastest(step, args.repeats if grid < 128 else 1)
            tag = "bf16" if precision.startswith("bf16") else "fp32"
            rate = flops / seconds / 1e9
            share = conv_share(step)
            print(
                f"{model:13s} {grid:5d} {size:6s} {precision:10s} {flops / 1e9:11.2f} "
                f"{seconds:7.3f} {rate:8.1f} {rate / peak[f'conv {tag}']:8.1%} {share:8.1%}"
            )


if __name__ == "__main__":
    main()
