"""CPU speed and memory of the four networks at the paper's sizes.

For every case (model, precision) a fresh subprocess builds the model from its Hydra config
(``dpocc/conf/model/<name>.yaml``), runs one untimed full-size warm-up iteration (oneDNN primitives,
and the first touch of the process's memory, which is slow on this virtual machine: the first
iteration often takes several times longer), then times ``--repeats`` forward and backward passes
of a batch ``B x T x 2 x H x W`` (default 4 x 20 x 2 x 128 x 128) of random valid masses with
teacher forcing. It reports the fastest forward seconds, the fastest forward+backward seconds and
the peak resident memory of the subprocess (``VmHWM``, which includes the interpreter and the
model, about 0.4 GB). Precisions: ``fp32`` and ``bf16`` (``torch.autocast("cpu",
torch.bfloat16)``).

Reference cases, built with the same weights:

* ``double_prong_4gate``, ``prednet_4gate``: the same networks written with four separate gate
  convolutions in NCHW (``tests/reference.py``), run in fp32 only;
* ``double_prong_nchw``: the fused double prong with ``channels_last=False``, fp32 only, to
  separate what the fused convolution and the layout each bring.

The summary prints the double prong's fastest forward+backward against the four-gate double
prong's fp32 time measured in the same run, then an interleaved comparison in one process
(``--compare-rounds`` rounds of double prong bf16, double prong fp32, four-gate fp32, one
fwd+bwd each), whose per-round ratios are robust to bursts of load from other processes, and
MIM's peak memory.

The sizes are those of docs/decisions.md, "Networks"; the timings and memory of other
implementations to compare with are under "Reference timings" there.

Usage::

    .venv/bin/python benchmarks/bench_models.py                 # everything (about 20 min here)
    .venv/bin/python benchmarks/bench_models.py --models double_prong double_prong_4gate \
        --batch 1 --frames 10                                    # a quick look

Timings on a shared machine are noisy (other processes take the cores, and OpenMP threads then
spin at barriers): compare ratios within one run, and raise ``--repeats`` for steadier minima.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))  # tests/reference.py: the four-gate reference networks
MODELS = (
    "double_prong",
    "double_prong_4gate",
    "double_prong_nchw",
    "prednet",
    "prednet_4gate",
    "predrnnpp",
    "mim",
)
RECURRENT = {"predrnnpp", "mim"}
FP32_ONLY = {"double_prong_4gate", "double_prong_nchw", "prednet_4gate"}
CONFIG = {
    "double_prong": "double_prong",
    "double_prong_4gate": "double_prong",
    "double_prong_nchw": "double_prong",
    "prednet": "prednet",
    "prednet_4gate": "prednet",
    "predrnnpp": "predrnnpp",
    "mim": "mim",
}


def build(name: str, size: int, checkpoint: str):
    """The model of case ``name`` from its Hydra config, at grid ``size``."""
    import hydra.utils
    from omegaconf import OmegaConf
    from reference import SeparateGatePredNet, separate_gate_double_prong

    from dpocc.models.prednet import PredNet

    cfg = OmegaConf.load(ROOT / "dpocc" / "conf" / "model" / f"{CONFIG[name]}.yaml")
    if "height" in cfg:
        cfg.height = cfg.width = size
    if checkpoint != "config":
        cfg.checkpoint = checkpoint == "on"
    if name == "double_prong_nchw":
        cfg.channels_last = False
    model = hydra.utils.instantiate(cfg)
    if name == "double_prong_4gate":
        model = separate_gate_double_prong(model)
    elif name == "prednet_4gate":
        assert isinstance(model, PredNet)
        model = SeparateGatePredNet.from_fused(model)
    return model


def set_threads(threads: int) -> None:
    """Use ``threads`` CPU threads (0: torch's default)."""
    import torch

    if threads > 0:
        torch.set_num_threads(threads)


def peak_rss_gb() -> float:
    """High-water mark of this process's resident memory, GB."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024**2
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2


def run_case(args: argparse.Namespace) -> dict:
    """Child process: time one (model, precision) case and return its figures."""
    import torch

    set_threads(args.threads)
    torch.manual_seed(0)
    name, precision = args.case.split(":")
    model = build(name, args.size, args.checkpoint)
    params = sum(p.numel() for p in model.parameters())
    b, t, s = args.batch, args.frames, args.size
    raw = torch.rand(b, t, 2, s, s)
    masses = raw / raw.sum(dim=2, keepdim=True).clamp_min(1.0)
    mask = torch.rand(b, t, s, s) < 0.05
    autocast = torch.autocast("cpu", dtype=torch.bfloat16, enabled=precision == "bf16")

    def once(m, k):
        start = time.perf_counter()
        with autocast:
            pred = model(m, k)
            loss = (pred.masses.float() - m).abs().mean()
        forward = time.perf_counter() - start
        loss.backward()
        total = time.perf_counter() - start
        model.zero_grad(set_to_none=True)
        return forward, total

    if args.warmup == "full":
        warmup = once(masses, mask)[1]
    else:
        warmup = once(masses[:, :2], mask[:, :2])[1]
    runs = [once(masses, mask) for _ in range(args.repeats)]
    forward = min(r[0] for r in runs)
    total = min(r[1] for r in runs)
    return {
        "case": args.case,
        "params": params,
        "forward_s": forward,
        "forward_backward_s": total,
        "runs": runs,
        "warmup_s": warmup,
        "peak_rss_gb": peak_rss_gb(),
        "threads": torch.get_num_threads(),
    }


def run_compare(args: argparse.Namespace) -> dict:
    """Child process: the double prong (fp32, bf16) and its four-gate copy, interleaved.

    One warm-up each, then ``--compare-rounds`` rounds of one fwd+bwd per variant, so that a
    burst of load from other processes hits every variant of a round alike.
    """
    import statistics

    import torch
    from reference import separate_gate_double_prong

    set_threads(args.threads)
    torch.manual_seed(0)
    fused = build("double_prong", args.size, args.checkpoint)
    separate = separate_gate_double_prong(fused)
    b, t, s = args.batch, args.frames, args.size
    raw = torch.rand(b, t, 2, s, s)
    masses = raw / raw.sum(dim=2, keepdim=True).clamp_min(1.0)
    mask = torch.rand(b, t, s, s) < 0.05
    variants = {
        "double_prong bf16": (fused, True),
        "double_prong fp32": (fused, False),
        "double_prong_4gate fp32": (separate, False),
    }

    def once(model, bf16):
        start = time.perf_counter()
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            loss = (model(masses, mask).masses.float() - masses).abs().mean()
        loss.backward()
        model.zero_grad(set_to_none=True)
        return time.perf_counter() - start

    for model, bf16 in variants.values():
        once(model, bf16)
    rounds = [{k: once(*v) for k, v in variants.items()} for _ in range(args.compare_rounds)]
    ref = "double_prong_4gate fp32"
    others = [k for k in variants if k != ref]
    median = {k: statistics.median(r[ref] / r[k] for r in rounds) for k in others}
    fastest = {k: min(r[ref] for r in rounds) / min(r[k] for r in rounds) for k in others}
    return {"rounds": rounds, "median_ratio": median, "fastest_ratio": fastest}


def spawn(case: str, args: argparse.Namespace) -> dict:
    cmd = [
        sys.executable,
        __file__,
        "--case",
        case,
        "--batch",
        str(args.batch),
        "--frames",
        str(args.frames),
        "--size",
        str(args.size),
        "--checkpoint",
        args.checkpoint,
        "--warmup",
        args.warmup,
        "--repeats",
        str(args.rnn_repeats if case.split(":")[0] in RECURRENT else args.repeats),
        "--compare-rounds",
        str(args.compare_rounds),
        "--threads",
        str(args.threads),
    ]
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT)
    if proc.returncode != 0:
        return {"case": case, "error": (proc.stderr or proc.stdout).strip().splitlines()[-1:]}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--models", nargs="+", choices=MODELS, default=list(MODELS))
    parser.add_argument(
        "--precisions", nargs="+", choices=("fp32", "bf16"), default=["fp32", "bf16"]
    )
    parser.add_argument("--batch", type=int, default=4)
    parser.add_argument("--frames", type=int, default=20)
    parser.add_argument("--size", type=int, default=128, help="grid height = width, cells")
    parser.add_argument(
        "--checkpoint",
        choices=("config", "on", "off"),
        default="config",
        help="per-step activation checkpointing: as in the config file, or forced on/off",
    )
    parser.add_argument(
        "--warmup",
        choices=("full", "short"),
        default="full",
        help="untimed warm-up: one full-size iteration, or the full batch with 2 frames",
    )
    parser.add_argument(
        "--repeats", type=int, default=2, help="timed iterations per PredNet-family case (min)"
    )
    parser.add_argument(
        "--rnn-repeats", type=int, default=1, help="timed iterations per PredRNN++ / MIM case"
    )
    parser.add_argument(
        "--compare-rounds",
        type=int,
        default=3,
        help="rounds of the interleaved double prong vs four-gate comparison (0: skip)",
    )
    parser.add_argument(
        "--compare-only", action="store_true", help="run only the interleaved comparison"
    )
    parser.add_argument(
        "--threads", type=int, default=0, help="CPU threads per case (0: torch's default)"
    )
    parser.add_argument("--case", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.case:
        print(json.dumps(run_compare(args) if args.case == "compare" else run_case(args)))
        return

    print(
        f"batch {args.batch} x {args.frames} x 2 x {args.size} x {args.size}, teacher forcing, "
        f"checkpoint={args.checkpoint}, {args.warmup} warm-up, fastest of {args.repeats} runs "
        f"({args.rnn_repeats} for PredRNN++/MIM), CPU threads: {args.threads or 'torch default'}"
    )
    header = (
        f"{'model':20s} {'precision':9s} {'params':>10s} {'fwd s':>8s} {'fwd+bwd s':>10s} "
        f"{'peak GB':>8s}   fwd+bwd of each run (warm-up)"
    )
    print(header)
    print("-" * len(header))
    results: dict[tuple[str, str], dict] = {}
    for name in [] if args.compare_only else args.models:
        for precision in args.precisions:
            if precision != "fp32" and name in FP32_ONLY:
                continue
            r = spawn(f"{name}:{precision}", args)
            results[(name, precision)] = r
            if "error" in r:
                print(f"{name:20s} {precision:9s} failed: {r['error']}")
                continue
            print(
                f"{name:20s} {precision:9s} {r['params']:>10,d} {r['forward_s']:>8.2f} "
                f"{r['forward_backward_s']:>10.2f} {r['peak_rss_gb']:>8.2f}   "
                + f"({r['warmup_s']:.2f}) "
                + " ".join(f"{total:.2f}" for _, total in r["runs"]),
                flush=True,
            )

    def fb(name: str, precision: str) -> float | None:
        r = results.get((name, precision))
        return None if r is None or "error" in r else r["forward_backward_s"]

    print()
    for fused, ref in (("double_prong", "double_prong_4gate"), ("prednet", "prednet_4gate")):
        base = fb(ref, "fp32")
        options = {p: fb(fused, p) for p in args.precisions if fb(fused, p) is not None}
        if base is None or not options:
            continue
        best = min(options, key=options.get)
        print(
            f"{fused}: fastest fwd+bwd {options[best]:.2f} s ({best}) vs {ref} fp32 {base:.2f} s: "
            f"{base / options[best]:.2f}x"
        )
        if fb(fused, "fp32") is not None:
            print(f"{fused}: fused fp32 vs {ref} fp32: {base / fb(fused, 'fp32'):.2f}x")
    if fb("double_prong_nchw", "fp32") is not None and fb("double_prong", "fp32") is not None:
        print(
            "double_prong fp32: channels-last vs NCHW: "
            f"{fb('double_prong_nchw', 'fp32') / fb('double_prong', 'fp32'):.2f}x"
        )
    if args.compare_rounds > 0 and {"double_prong", "double_prong_4gate"} <= set(args.models):
        r = spawn("compare", args)
        print()
        if "error" in r:
            print(f"interleaved comparison failed: {r['error']}")
        else:
            print(
                f"interleaved in one process, fwd+bwd s per round ({args.compare_rounds} rounds):"
            )
            for key in r["rounds"][0]:
                times = " ".join(f"{rd[key]:.2f}" for rd in r["rounds"])
                print(f"  {key:24s} {times}")
            for key, ratio in r["median_ratio"].items():
                print(
                    f"  double_prong_4gate fp32 / {key}: fastest / fastest "
                    f"{r['fastest_ratio'][key]:.2f}x, median of rounds {ratio:.2f}x"
                )
    for precision in args.precisions:
        r = results.get(("mim", precision))
        if r and "error" not in r:
            print(f"mim {precision}: peak {r['peak_rss_gb']:.2f} GB (goal < 12 GB at batch 4)")


if __name__ == "__main__":
    main()
