"""LightningDataModule over eOGM shards (see :mod:`dpocc.shards`).

Each item is one window of ``T`` consecutive frames::

    {"masses": (T, 2, H, W) float32, "mask": (T, H, W) float32,
     "poses": (T, 4, 4) float64 world_from_vehicle (m), "segment": str, "start": int}

Training draws ``samples_per_epoch`` windows per epoch (the paper: 2000; docs/decisions.md,
"Optimizer and schedule") from the training windows with :class:`EpochSampler`, whose order depends
only on ``(seed, epoch)``. The training loader (:class:`ResumableLoader`) saves its position within
the epoch in every checkpoint, so a run resumed from a checkpoint written mid-epoch draws the rest
of that epoch's windows, not its first ones again, and sees the same windows as an uninterrupted
run. Under DDP every sampler hands each rank its own share itself (the Trainer runs with
``use_distributed_sampler=False``).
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

__all__ = ["EpochSampler", "OccupancyDataModule", "ResumableLoader", "ShardedSequentialSampler"]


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
        self.skip = 0  # indices of this rank's list left out at the start of the next iteration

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
        skip, self.skip = self.skip, 0
        return iter(idx[rank::world][skip:].tolist())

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


class ResumableLoader(DataLoader):
    """The training DataLoader; Lightning saves its :meth:`state_dict` (the epoch and the batches
    handed out in it) in every checkpoint and loads it back on resume.

    Iteration starts lazily, at the first batch asked for: by then Lightning has called
    :meth:`EpochSampler.set_epoch`, so worker processes never prefetch another epoch's windows.
    After :meth:`load_state_dict` the first iteration of the saved epoch leaves out the batches
    that epoch had already handed out.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        if not isinstance(self.sampler, EpochSampler) or self.batch_size is None:
            raise TypeError("ResumableLoader needs an EpochSampler and a batch_size")
        self._epoch = 0
        self._batches = 0  # batches handed out in epoch self._epoch
        self._resume: tuple[int, int] | None = None  # (epoch, batches) to skip, from a checkpoint

    def __iter__(self) -> Iterator[Any]:
        sampler: EpochSampler = self.sampler  # type: ignore[assignment]
        self._epoch, self._batches = sampler.epoch, 0
        if self._resume is not None:
            epoch, batches = self._resume
            self._resume = None
            if epoch == sampler.epoch:
                sampler.skip = batches * int(self.batch_size)  # type: ignore[arg-type]
                self._batches = batches
        for batch in super().__iter__():
            self._batches += 1
            yield batch

    def state_dict(self) -> dict[str, int]:
        return {"epoch": self._epoch, "batches": self._batches}

    def load_state_dict(self, state: dict[str, int]) -> None:
        self._resume = (int(state["epoch"]), int(state["batches"]))


class OccupancyDataModule(L.LightningDataModule):
    """Train / val / test windows of an eOGM dataset.

    Args:
        root: dataset directory written by ``python -m dpocc.generate``.
        batch_size: training batch size (the paper's code: 16).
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

    def _loader(
        self, ds: Dataset, batch_size: int, sampler: Sampler[int], cls: type = DataLoader
    ) -> DataLoader:
        return cls(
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
        return self._loader(ds, self.batch_size, sampler, ResumableLoader)

    def val_dataloader(self) -> DataLoader:
        ds = self._open("val")
        return self._loader(ds, self.eval_batch_size, ShardedSequentialSampler(len(ds)))

    def test_dataloader(self) -> DataLoader:
        ds = self._open("test")
        return self._loader(ds, self.eval_batch_size, ShardedSequentialSampler(len(ds)))
