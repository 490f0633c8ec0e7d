"""Training speed alone and beside one busy process: the slowdown under load.

    python benchmarks/bench_contention.py                        # demo MIM, the project default
    python benchmarks/bench_contention.py --threads 1 2 auto     # compare thread settings
    python benchmarks/bench_contention.py --model double_prong --steps 8
    python benchmarks/bench_contention.py --model mim --hidden 8 --size 32 --threads 2 --alone

A training step loop (forward, loss, backward, Adam) of one network at the demo's widths (a
48 x 48 grid by default, 20-frame windows, batch 4, random eOGM-like masses) runs for
``--steps`` steps, first on a quiet machine, then beside one process that keeps a core busy
(``yes > /dev/null``), for each thread setting given. ``auto`` is the project default
(:class:`dpocc.threads.ThreadTuner`, which picks torch's intra-op thread count from measured
step times); a number fixes the thread count. It prints seconds per step alone and beside the
busy process, and their ratio (target: <= 2.5x for the default: a run slows down at most in
proportion to the load).

Each setting runs in its own process, so thread pools and OpenMP state never carry over.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time

import torch

MODELS = ("mim", "double_prong", "predrnnpp", "prednet")


def build_net(model: str, size: int, hidden: int) -> torch.nn.Module:
    """The demo preset's narrow networks (``hidden``: channels of MIM and PredRNN++)."""
    from dpocc.models import MIM, DoubleProng, PredNet, PredRNNpp

    if model == "mim":
        return MIM(height=size, width=size, hidden_channels=hidden)
    if model == "predrnnpp":
        return PredRNNpp(hidden_channels=hidden, kernel_size=3)
    if model == "prednet":
        return PredNet(stack_sizes=(2, 16, 24))
    return DoubleProng(static_stack_sizes=(2, 16, 32), dynamic_stack_sizes=(2, 16))


def worker(model: str, threads: str, steps: int, size: int, batch: int, hidden: int) -> dict:
    """Run the step loop in this process; return seconds per step and the threads used."""
    from dpocc.forecaster import OccupancyForecaster
    from dpocc.threads import ThreadTuner

    torch.manual_seed(0)
    module = OccupancyForecaster(
        build_net(model, size, hidden),
        sequence_length=20,
        extrap_start=None,
        alpha=10.0,
        masked_weight=0.0,
        train_fusion_normalized=False,
        eval_fusion_normalized=True,
        optimizer={"_target_": "torch.optim.Adam", "_partial_": True, "lr": 1e-3},
    )
    opt = module.configure_optimizers()
    gen = torch.Generator().manual_seed(0)
    occ = (torch.rand(batch, 20, size, size, generator=gen) < 0.1).float() * 0.95
    free = (1 - occ / 0.95) * (torch.rand(batch, 20, size, size, generator=gen) < 0.7) * 0.95
    batch_ = {
        "masses": torch.stack([occ, free], dim=2),
        "mask": (torch.rand(batch, 20, size, size, generator=gen) < 0.02).float(),
    }
    tuner = ThreadTuner() if threads == "auto" else None
    if tuner is None:
        torch.set_num_threads(int(threads))

    def step() -> None:
        loss, _ = module._loss(batch_)
        opt.zero_grad()
        loss.backward()
        opt.step()

    step()  # warm-up (allocations, oneDNN primitives)
    used = []
    t0 = time.perf_counter()
    for _ in range(steps):
        if tuner is not None:
            tuner.step_started()
        step()
        if tuner is not None:
            tuner.step_ended()
        used.append(torch.get_num_threads())
    return {"s_per_step": (time.perf_counter() - t0) / steps, "threads": used}


def _exit_on_sigterm(signum, frame) -> None:
    raise SystemExit(128 + signum)  # runs the finally blocks: the busy process is stopped


def measure(args: argparse.Namespace, threads: str, busy: bool) -> dict:
    hog = subprocess.Popen(["yes"], stdout=subprocess.DEVNULL) if busy else None
    try:
        cmd = [sys.executable, __file__, "--worker", threads, "--model", args.model]
        cmd += ["--steps", str(args.steps), "--size", str(args.size), "--batch", str(args.batch)]
        cmd += ["--hidden", str(args.hidden)]
        out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
        return json.loads(out.strip().splitlines()[-1])
    finally:
        if hog is not None:
            hog.kill()
            hog.wait()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--model", default="mim", choices=MODELS)
    p.add_argument("--threads", nargs="+", default=["auto"], help="auto and/or thread counts")
    p.add_argument("--steps", type=int, default=24)
    p.add_argument("--size", type=int, default=48)
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--hidden", type=int, default=12, help="channels of MIM and PredRNN++")
    p.add_argument("--alone", action="store_true", help="only the quiet-machine measurement")
    p.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = p.parse_args()
    signal.signal(signal.SIGTERM, _exit_on_sigterm)
    if args.worker is not None:
        res = worker(args.model, args.worker, args.steps, args.size, args.batch, args.hidden)
        print(json.dumps(res))
        return
    print(
        f"{args.model}, {args.size} x {args.size}, batch {args.batch}, {args.steps} steps, "
        f"{os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}"
    )
    print("| threads | alone s/step | beside a busy core s/step | ratio | threads used (busy) |")
    print("|---|---|---|---|---|")
    for threads in args.threads:
        alone = measure(args, threads, busy=False)
        if args.alone:
            print(f"| {threads} | {alone['s_per_step']:.3f} | | | |", flush=True)
            continue
        loaded = measure(args, threads, busy=True)
        ratio = loaded["s_per_step"] / alone["s_per_step"]
        used = sorted(set(loaded["threads"]))
        print(
            f"| {threads} | {alone['s_per_step']:.3f} | {loaded['s_per_step']:.3f} | "
            f"{ratio:.2f}x | {used} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
