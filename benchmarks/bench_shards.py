"""What the data checks cost: opening a shard (header, CRC-32, values) and the per-step check of
the weights (dpocc.guards), on CPU.

A segment of ``--frames`` frames of a ``--size`` x ``--size`` grid is written with
dpocc.shards.write_segment (valid random masses); opening it is timed part by part, the best of
``--repeats`` runs with the file in the page cache: the ``.npy`` header and memory map alone,
the CRC-32 pass, the value check (:func:`dpocc.shards.check_values` of masses, mask and poses),
and the whole first open of :class:`dpocc.shards.ShardDataset` (all of them). The weight check is
timed on each network of ``dpocc/conf/model/`` at its paper size.

    .venv/bin/python benchmarks/bench_shards.py [--size 128] [--frames 200] [--repeats 5]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import hydra
import numpy as np
import torch
from omegaconf import OmegaConf

from dpocc.guards import nonfinite_tensors
from dpocc.shards import (
    ShardDataset,
    build_manifest,
    check_values,
    write_manifest,
    write_segment,
)
from dpocc.shards.format import _file_crc32

CONF = Path(__file__).resolve().parents[1] / "dpocc" / "conf" / "model"


def best_seconds(fn: Callable[[], object], repeats: int) -> float:
    fn()  # warm-up (and page cache)
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def write_dataset(root: Path, frames: int, size: int) -> Path:
    rng = np.random.default_rng(0)
    o = rng.uniform(0, 1, (frames, size, size)).astype(np.float32)
    f = rng.uniform(0, 1, (frames, size, size)).astype(np.float32) * (1 - o)
    masses = np.stack([o, f], 1).astype(np.float16)
    masses[..., 0, :, :] = np.minimum(masses[..., 0, :, :], 1 - masses[..., 1, :, :])
    mask = (rng.uniform(0, 1, (frames, size, size)) > 0.97).astype(np.uint8)
    rec = write_segment(
        root,
        "s",
        masses,
        mask,
        timestamps=list(range(frames)),
        poses=np.tile(np.eye(4), (frames, 1, 1)),
        segment_hash="b",
    )
    dataset = {
        "sequence_length": 20,
        "split": {"seed": 0, "fractions": {"train": 1.0, "val": 0.0, "test": 0.0}},
    }
    kw = {"settings": {}, "segment_hash": "b", "dataset": dataset}
    grid = {"height": size, "width": size, "resolution": 0.33}
    write_manifest(root, build_manifest([rec], grid=grid, **kw))
    return root / rec["dir"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        seg = write_dataset(Path(tmp), args.frames, args.size)
        files = {k: seg / f"{k}.npy" for k in ("masses", "mask", "poses")}
        mb = sum(p.stat().st_size for p in files.values()) / 1e6
        print(f"segment: {args.frames} frames of {args.size} x {args.size}, {mb:.1f} MB")

        def header() -> None:
            for p in files.values():
                np.load(p, mmap_mode="r")

        def crc() -> None:
            for p in files.values():
                _file_crc32(p)

        def values() -> None:
            for k, p in files.items():
                check_values(k, np.load(p, mmap_mode="r"), str(p))

        def first_open() -> None:
            ShardDataset(tmp, "train")._open("s")

        def first_open_size() -> None:
            ShardDataset(tmp, "train", verify="size")._open("s")

        t_open = best_seconds(first_open, args.repeats)
        for name, fn in (
            ("header + memory map", header),
            ("CRC-32", crc),
            ("values", values),
            ("first open, verify=size", first_open_size),
        ):
            t = best_seconds(fn, args.repeats)
            print(f"  {name:<26} {1e3 * t:8.2f} ms  ({100 * t / t_open:5.1f} % of a first open)")
        print(f"  {'first open (default)':<26} {1e3 * t_open:8.2f} ms  ({mb / t_open:.0f} MB/s)")
    print("weight check per training step (paper sizes):")
    for cfg_file in sorted(CONF.glob("*.yaml")):
        cfg = OmegaConf.to_container(OmegaConf.load(cfg_file), resolve=True)
        cfg.pop("defaults", None)
        if "height" in cfg:
            cfg["height"] = cfg["width"] = args.size
        net = hydra.utils.instantiate(cfg)
        n = sum(p.numel() for p in net.parameters())
        t = best_seconds(lambda net=net: nonfinite_tensors(net.named_parameters()), args.repeats)
        print(f"  {cfg_file.stem:<14} {n / 1e6:5.2f} M parameters  {1e3 * t:6.2f} ms")


if __name__ == "__main__":
    main()
