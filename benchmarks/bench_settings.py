"""Execution settings of one network, compared in one process: precision, layout, checkpointing.

For a network built from its Hydra config (``dpocc/conf/model/<model>.yaml``, with ``--set``
overrides such as ``hidden_channels=8``), every combination of

* precision: fp32, or bf16 autocast (``torch.autocast("cpu", torch.bfloat16)``);
* layout: ``channels_last`` true (NHWC convolutions) or false (NCHW);
* ``checkpoint``: per-step activation checkpointing on or off

is built with the same weights. After one untimed warm-up each, ``--rounds`` rounds time one
teacher-forced forward+backward pass of every variant in turn on a batch ``B x T x 2 x H x W`` of
random valid masses, so a burst of load from another process hits every variant of a round alike.
The table gives each variant's fastest and median seconds, its median per-round ratio to the
config's own setting (``x config``: above 1 is slower), and the bytes of the tensors its forward
pass keeps for the backward pass (counted through ``torch.autograd.graph.saved_tensors_hooks``,
each storage once): the activation memory that checkpointing trades for recomputation, which
grows with batch x frames. Numerics do not depend on the setting except through bf16 rounding
(the tests check layout and checkpointing give the same result).

Usage::

    .venv/bin/python benchmarks/bench_settings.py --model mim --size 32 --set hidden_channels=8
    .venv/bin/python benchmarks/bench_settings.py --model predrnnpp --size 128 --batch 1
"""

from __future__ import annotations

import argparse
import itertools
import statistics
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]


def build(model: str, size: int, sets: list[str], **execution: bool) -> torch.nn.Module:
    """The network ``model`` from its config at grid ``size``, with overrides and settings."""
    import hydra.utils
    from omegaconf import OmegaConf

    cfg = OmegaConf.load(ROOT / "dpocc" / "conf" / "model" / f"{model}.yaml")
    if "height" in cfg:
        cfg.height = cfg.width = size
    cfg.merge_with_dotlist(sets)
    for key, value in execution.items():
        setattr(cfg, key, value)
    torch.manual_seed(0)
    return hydra.utils.instantiate(cfg)


def saved_bytes(run) -> int:
    """Bytes of the distinct storages that ``run()`` saves for backward outside checkpoints."""
    seen: dict[int, int] = {}

    def pack(t: torch.Tensor) -> torch.Tensor:
        storage = t.untyped_storage()
        seen[storage.data_ptr()] = storage.nbytes()
        return t

    with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        run()
    return sum(seen.values())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--model", required=True, choices=("double_prong", "prednet", "predrnnpp", "mim")
    )
    parser.add_argument("--size", type=int, default=128, help="grid height = width, cells")
    parser.add_argument("--batch", type=int, default=4)
    parser.add_argument("--frames", type=int, default=20)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument(
        "--set", nargs="*", default=[], help="model config overrides, e.g. hidden_channels=8"
    )
    parser.add_argument(
        "--precisions", nargs="+", choices=("fp32", "bf16"), default=["fp32", "bf16"]
    )
    parser.add_argument("--layouts", nargs="+", choices=("nhwc", "nchw"), default=["nhwc", "nchw"])
    parser.add_argument("--checkpoints", nargs="+", choices=("off", "on"), default=["off", "on"])
    parser.add_argument("--threads", type=int, default=0, help="CPU threads (0: torch default)")
    args = parser.parse_args()
    if args.threads > 0:
        torch.set_num_threads(args.threads)

    from omegaconf import OmegaConf

    cfg = OmegaConf.load(ROOT / "dpocc" / "conf" / "model" / f"{args.model}.yaml")
    cfg.merge_with_dotlist(args.set)
    default = ("fp32", bool(cfg.channels_last), bool(cfg.checkpoint))

    b, t, s = args.batch, args.frames, args.size
    gen = torch.Generator().manual_seed(0)
    raw = torch.rand(b, t, 2, s, s, generator=gen)
    masses = raw / raw.sum(dim=2, keepdim=True).clamp_min(1.0)
    mask = torch.rand(b, t, s, s, generator=gen) < 0.05

    variants = {}
    layouts = [layout == "nhwc" for layout in args.layouts]
    checkpoints = [ckpt == "on" for ckpt in args.checkpoints]
    for precision, layout, ckpt in itertools.product(args.precisions, layouts, checkpoints):
        model = build(args.model, s, args.set, channels_last=layout, checkpoint=ckpt)
        variants[(precision, layout, ckpt)] = model
    if default not in variants:
        raise SystemExit(f"the config's own setting {default} is not among the variants measured")
    params = sum(p.numel() for p in next(iter(variants.values())).parameters())

    def forward_loss(model, bf16: bool) -> torch.Tensor:
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            return (model(masses, mask).masses.float() - masses).abs().mean()

    def once(key) -> float:
        model = variants[key]
        start = time.perf_counter()
        forward_loss(model, key[0] == "bf16").backward()
        model.zero_grad(set_to_none=True)
        return time.perf_counter() - start

    stored = {}
    for key, model in variants.items():
        once(key)
        stored[key] = saved_bytes(lambda m=model, k=key: forward_loss(m, k[0] == "bf16"))
    rounds = [{key: once(key) for key in variants} for _ in range(args.rounds)]

    extra = " ".join(args.set)
    print(
        f"{args.model} {extra} ({params:,d} parameters), batch {b} x {t} x 2 x {s} x {s}, "
        f"teacher forcing, {args.rounds} interleaved rounds, {torch.get_num_threads()} threads; "
        f"config: {default[0]}, channels_last={default[1]}, checkpoint={default[2]}"
    )
    header = (
        f"{'precision':9s} {'channels_last':13s} {'checkpoint':10s} {'fastest s':>9s} "
        f"{'median s':>9s} {'x config':>8s} {'stored MB':>9s}"
    )
    print(header)
    print("-" * len(header))
    for key in variants:
        times = [r[key] for r in rounds]
        ratio = statistics.median(r[key] / r[default] for r in rounds)
        mark = "  <- config" if key == default else ""
        print(
            f"{key[0]:9s} {key[1]!s:13s} {key[2]!s:10s} {min(times):9.2f} "
            f"{statistics.median(times):9.2f} {ratio:8.2f} {stored[key] / 1e6:9.1f}{mark}"
        )


if __name__ == "__main__":
    main()
