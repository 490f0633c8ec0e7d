"""Training throughput (sequences/s) and the data loader's throughput on CPU.

    python benchmarks/bench_train.py                       # double prong, paper size (128 x 128)
    python benchmarks/bench_train.py --model prednet --size 64 --batch 2

It writes a small shard dataset (random eOGM-like masses, the real on-disk format) to a temporary
directory, then measures in one run:

- one training step (forward, loss, backward, Adam) of the LightningModule's loss in fp32 and
  with bf16 autocast, as sequences per second;
- the DataModule's training loader alone (memory-mapped float16 shards to float32 batches), with
  0 and 2 worker processes, and its ratio to the training step's need (target: >= 10x).
"""

from __future__ import annotations

import argparse
import contextlib
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from omegaconf import OmegaConf

from dpocc.data import OccupancyDataModule
from dpocc.forecaster import OccupancyForecaster
from dpocc.shards import build_manifest, write_manifest, write_segment

CONF = Path(__file__).resolve().parents[1] / "dpocc" / "conf" / "model"


def write_dataset(root: Path, size: int, segments: int, frames: int, seq: int) -> None:
    rng = np.random.default_rng(0)
    records = []
    for s in range(segments):
        occ = (rng.random((frames, size, size)) < 0.1).astype(np.float32) * 0.95
        free = (1 - occ / 0.95) * (rng.random((frames, size, size)) < 0.7) * 0.95
        masses = np.stack([occ, free], axis=1).astype(np.float16)
        mask = (rng.random((frames, size, size)) < 0.01).astype(np.uint8)
        mask[:, 0, 0] = 1  # every frame has a moving object: every window trains
        records.append(
            write_segment(
                root,
                f"bench-{s}",
                masses,
                mask,
                timestamps=list(range(frames)),
                poses=np.broadcast_to(np.eye(4), (frames, 4, 4)),
                segment_hash="bench",
            )
        )
    manifest = build_manifest(
        records,
        settings={"bench": True},
        segment_hash="bench",
        grid={"height": size, "width": size, "resolution": 1 / 3},
        dataset={
            "sequence_length": seq,
            "split": {"seed": 0, "fractions": {"train": 0.5, "val": 0.25, "test": 0.25}},
        },
    )
    write_manifest(root, manifest)


def time_train(module: OccupancyForecaster, batch: dict, bf16: bool, steps: int) -> float:
    opt = torch.optim.Adam(module.parameters(), lr=1e-5)
    ctx = torch.autocast("cpu", dtype=torch.bfloat16) if bf16 else contextlib.nullcontext()
    best = float("inf")
    for i in range(steps + 1):
        t0 = time.perf_counter()
        with ctx:
            loss, _ = module._loss(batch)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if i > 0:  # the first step warms up
            best = min(best, time.perf_counter() - t0)
    return best


def time_loader(dm: OccupancyDataModule, batches: int) -> float:
    loader = dm.train_dataloader()
    it = iter(loader)
    next(it)  # worker start-up is not throughput
    t0 = time.perf_counter()
    n = 0
    for _ in range(batches):
        b = next(it)
        n += len(b["masses"])
    return n / (time.perf_counter() - t0)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--model", default="double_prong", help="a dpocc/conf/model/ name")
    p.add_argument("--size", type=int, default=128, help="grid cells per side")
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--seq", type=int, default=20)
    p.add_argument("--extrap-start", type=int, default=5, help="-1: teacher forcing (stage 1)")
    p.add_argument("--steps", type=int, default=2)
    args = p.parse_args()

    net_cfg = OmegaConf.to_container(OmegaConf.load(CONF / f"{args.model}.yaml"))
    for key in ("height", "width"):
        if key in net_cfg:
            net_cfg[key] = args.size
    extrap = None if args.extrap_start < 0 else args.extrap_start
    module = OccupancyForecaster(
        net_cfg,
        sequence_length=args.seq,
        extrap_start=extrap,
        alpha=10.0,  # the paper's loss (dpocc/conf/loss/paper.yaml)
        masked_weight=0.0,
        train_fusion_normalized=False,
        eval_fusion_normalized=True,
    )
    params = sum(p.numel() for p in module.net.parameters())
    with tempfile.TemporaryDirectory() as tmp:
        write_dataset(Path(tmp), args.size, segments=4, frames=args.seq * 3, seq=args.seq)
        dm = OccupancyDataModule(tmp, batch_size=args.batch, samples_per_epoch=10_000)
        dm.setup("fit")
        batch = next(iter(dm.train_dataloader()))
        batch = {k: batch[k] for k in ("masses", "mask")}
        print(
            f"{args.model} ({params:,} parameters), batch {args.batch} x {args.seq} x 2 x "
            f"{args.size} x {args.size}, extrap_start={extrap}, torch threads "
            f"{torch.get_num_threads()}"
        )
        train_rate = {}
        for bf16 in (False, True):
            sec = time_train(module, batch, bf16, args.steps)
            train_rate[bf16] = args.batch / sec
            name = "bf16 autocast" if bf16 else "fp32"
            print(f"  train step {name:14s} {sec:7.2f} s/step  {train_rate[bf16]:7.2f} sequences/s")
        need = max(train_rate.values())
        for workers in (0, 2):
            dm_w = OccupancyDataModule(
                tmp, batch_size=args.batch, samples_per_epoch=10_000, num_workers=workers
            )
            dm_w.setup("fit")
            rate = time_loader(dm_w, batches=30)
            print(
                f"  loader {workers} workers        {rate:9.1f} sequences/s  "
                f"({rate / need:.0f}x the fastest training step's need)"
            )


if __name__ == "__main__":
    main()
