"""LightningDataModule over eOGM shards (see :mod:`dpocc.shards`).

Each item is one window of ``T`` consecutive frames::

    {"masses": (T, 2, H, W) float32, "mask": (T, H, W) float32,
     "poses": (T, 4, 4) float64 world_from_vehicle (m), "segment": str, "start": int}

Training draws ``samples_per_epoch`` windows per epoch (the paper: 2000, SPEC section 6) from the
training windows with :class:`EpochSampler`, whose order depends only on ``(seed, epoch)``: a run
resumed from a checkpoint sees the same windows as an uninterrupted one. Under DDP every sampler
hands each rank its own share itself (the Trainer runs with ``use_distributed_sampler=False``).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import lightning as L
import torch
from torch.utils.data import DataLoader, Dataset, Sampler

from dpocc.shards import ShardDataset, ShardError, load_manifest

__all__ = ["EpochSampler", "OccupancyDataModule", "ShardedSequentialSampler"]


def _rank_world() -> tuple[int, int]:
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        return torch.distributed.get_rank(), torch.distributed.get_world_size()
    return 0, 1


class EpochSampler(Sampler[int]):
    """``samples_per_epoch`` indices of ``range(num_items)`` per epoch, seeded by (seed, epoch).

    Indices come from consecutive random permutations, so each item is drawn at most
    ``ceil(samples_per_epoch / num_items)`` times per epoch. With several ranks the epoch's list is
    split round-robin (padded by wrapping to a multiple of the world size).
    """

    def __init__(self, num_items: int, samples_per_epoch: int, seed: int = 0) -> None:
        if num_items <= 0:
            raise ValueError("EpochSampler needs at least one item to draw from")
        if samples_per_epoch <= 0:
            raise ValueError(f"samples_per_epoch must be positive, got {samples_per_epoch}")
        self.num_items = num_items
        self.samples_per_epoch = samples_per_epoch
        self.seed = seed
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        """Called by Lightning at the start of each epoch."""
        self.epoch = epoch

    def _epoch_indices(self) -> torch.Tensor:
        gen = torch.Generator().manual_seed(self.seed * 1_000_003 + self.epoch)
        reps = math.ceil(self.samples_per_epoch / self.num_items)
        perms = [torch.randperm(self.num_items, generator=gen) for _ in range(reps)]
        return torch.cat(perms)[: self.samples_per_epoch]

    def __iter__(self) -> Iterator[int]:
        rank, world = _rank_world()
        idx = self._epoch_indices()
        total = math.ceil(len(idx) / world) * world
        idx = torch.cat([idx, idx[: total - len(idx)]])
        return iter(idx[rank::world].tolist())

    def __len__(self) -> int:
        _, world = _rank_world()
        return math.ceil(self.samples_per_epoch / world)


class ShardedSequentialSampler(Sampler[int]):
    """All indices in order, split into contiguous per-rank blocks without padding.

    Evaluation sees every window exactly once in total; torchmetrics sums across ranks.
    """

    def __init__(self, num_items: int) -> None:
        self.num_items = num_items

    def _bounds(self) -> tuple[int, int]:
        rank, world = _rank_world()
        per = math.ceil(self.num_items / world)
        return min(rank * per, self.num_items), min((rank + 1) * per, self.num_items)

    def __iter__(self) -> Iterator[int]:
        lo, hi = self._bounds()
        return iter(range(lo, hi))

    def __len__(self) -> int:
        lo, hi = self._bounds()
        return hi - lo


class OccupancyDataModule(L.LightningDataModule):
    """Train / val / test windows of an eOGM dataset.

    Args:
        root: dataset directory written by ``python -m dpocc.generate``.
        batch_size: training batch size (the paper's code: 16, SPEC section 6).
        eval_batch_size: validation / test batch size (defaults to ``batch_size``).
        samples_per_epoch: training windows drawn per epoch (the paper: 2000).
        num_workers: DataLoader worker processes.
        pin_memory: pin host memory; ``None`` pins when CUDA is available.
        seed: seed of the per-epoch window draw.
        val_limit: keep only the first ``val_limit`` validation windows (the paper: 780), or all.
    """

    def __init__(
        self,
        root: str | Path,
        batch_size: int = 16,
        eval_batch_size: int | None = None,
        samples_per_epoch: int = 2000,
        num_workers: int = 0,
        pin_memory: bool | None = None,
        seed: int = 0,
        val_limit: int | None = None,
    ) -> None:
        super().__init__()
        for name, value in (("batch_size", batch_size), ("samples_per_epoch", samples_per_epoch)):
            if int(value) <= 0:
                raise ValueError(f"data.{name} must be a positive integer, got {value}")
        if num_workers < 0:
            raise ValueError(f"data.num_workers must be >= 0, got {num_workers}")
        self.root = Path(root)
        self.batch_size = int(batch_size)
        self.eval_batch_size = int(eval_batch_size or batch_size)
        self.samples_per_epoch = int(samples_per_epoch)
        self.num_workers = int(num_workers)
        self.pin_memory = torch.cuda.is_available() if pin_memory is None else bool(pin_memory)
        self.seed = int(seed)
        self.val_limit = val_limit
        self.datasets: dict[str, Dataset] = {}

    @property
    def manifest(self) -> dict[str, Any]:
        """The dataset manifest (grid, sequence length, windows per split, ...)."""
        return load_manifest(self.root)

    def _open(self, split: str) -> Dataset:
        if split not in self.datasets:
            ds = ShardDataset(self.root, split=split)
            if len(ds) == 0:
                raise ShardError(f"{self.root}: the {split!r} split has no windows")
            if split == "val" and self.val_limit is not None and len(ds) > self.val_limit:
                ds = torch.utils.data.Subset(ds, range(int(self.val_limit)))
            self.datasets[split] = ds
        return self.datasets[split]

    def setup(self, stage: str | None = None) -> None:
        if stage in (None, "fit"):
            self._open("train")
            self._open("val")
        if stage in (None, "fit", "validate"):
            self._open("val")
        if stage in (None, "test"):
            self._open("test")

    def _loader(self, ds: Dataset, batch_size: int, sampler: Sampler[int]) -> DataLoader:
        return DataLoader(
            ds,
            batch_size=batch_size,
            sampler=sampler,
            num_workers=self.num_workers,
            pin_memory=self.pin_memory,
            persistent_workers=self.num_workers > 0,
            drop_last=False,
        )

    def train_dataloader(self) -> DataLoader:
        ds = self._open("train")
        sampler = EpochSampler(len(ds), self.samples_per_epoch, seed=self.seed)
        return self._loader(ds, self.batch_size, sampler)

    def val_dataloader(self) -> DataLoader:
        ds = self._open("val")
        return self._loader(ds, self.eval_batch_size, ShardedSequentialSampler(len(ds)))

    def test_dataloader(self) -> DataLoader:
        ds = self._open("test")
        return self._loader(ds, self.eval_batch_size, ShardedSequentialSampler(len(ds)))
