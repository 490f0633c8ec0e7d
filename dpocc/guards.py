"""No checkpoint of non-finite weights: :class:`FiniteWeightsGuard`, a Lightning callback.

``dpocc.train`` adds it to every run. After each training step it checks that the network's
parameters are finite; at the first step that leaves a NaN or an infinity it stops the run with a
:class:`~dpocc.errors.NonFiniteWeightsError` naming the step, a bad tensor and the batch's
windows, and the checkpoint written on an exception (``interrupted.ckpt``) is skipped. Any
checkpoint about to be written with a non-finite tensor in its ``state_dict`` is refused. The
checkpoints saved before stay as they were. Cost: one sum per parameter tensor per step
(``benchmarks/bench_shards.py``).
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Mapping
from typing import Any

import lightning as L
import torch
from lightning.pytorch.callbacks import OnExceptionCheckpoint

from dpocc.errors import NonFiniteWeightsError

__all__ = ["FiniteWeightsGuard", "nonfinite_tensors"]

log = logging.getLogger(__name__)


def nonfinite_tensors(named: Iterable[tuple[str, Any]]) -> list[str]:
    """Names of the floating-point tensors of ``named`` that hold a NaN or an infinity."""
    items = [(n, t.detach()) for n, t in named if torch.is_tensor(t) and t.is_floating_point()]
    if not items:
        return []
    # A NaN or an infinity makes the sum non-finite; the sums are about 15x faster than isfinite
    # on CPU. Only when one is non-finite (or overflowed) is each tensor checked exactly.
    sums = [t.sum(dtype=torch.float32) for _, t in items]
    if bool(torch.isfinite(torch.stack([s.to(sums[0].device) for s in sums])).all()):
        return []
    return [n for n, t in items if not bool(torch.isfinite(t).all())]


def _windows(batch: Any, limit: int = 4) -> str:
    if not isinstance(batch, Mapping) or "segment" not in batch or "start" not in batch:
        return ""
    starts = batch["start"]
    starts = starts.tolist() if torch.is_tensor(starts) else list(starts)
    pairs = [f"{s}@{t}" for s, t in zip(batch["segment"], starts, strict=False)]
    more = f" and {len(pairs) - limit} more" if len(pairs) > limit else ""
    return f" (windows segment@start: {', '.join(pairs[:limit])}{more})"


class FiniteWeightsGuard(L.Callback):
    """Stop at the first step with non-finite weights; never save a checkpoint of them."""

    def on_train_batch_end(
        self, trainer: L.Trainer, pl_module: L.LightningModule, outputs: Any, batch: Any, idx: int
    ) -> None:
        bad = nonfinite_tensors(pl_module.named_parameters())
        if bad:
            raise NonFiniteWeightsError(
                f"training step {trainer.global_step} (epoch {trainer.current_epoch}, batch "
                f"{idx}{_windows(batch)}) left non-finite weights in {len(bad)} tensors, first "
                f"{bad[0]}; stopped, and no checkpoint of them is saved (the earlier ones are "
                f"kept): lower stage.lr, or check the data with python -m dpocc.shards verify"
            )

    def on_exception(
        self, trainer: L.Trainer, pl_module: L.LightningModule, exception: BaseException
    ) -> None:
        if not nonfinite_tensors(pl_module.state_dict().items()):
            return
        # Checkpoint callbacks run after this one (Lightning puts them last): skip their save.
        for cb in trainer.callbacks:
            if isinstance(cb, OnExceptionCheckpoint):
                cb.on_exception = _skip_exception_checkpoint  # type: ignore[method-assign]

    def on_save_checkpoint(
        self, trainer: L.Trainer, pl_module: L.LightningModule, checkpoint: dict[str, Any]
    ) -> None:
        bad = nonfinite_tensors(checkpoint.get("state_dict", {}).items())
        if bad:
            raise NonFiniteWeightsError(
                f"refusing to save a checkpoint at step {trainer.global_step}: non-finite values "
                f"in {len(bad)} tensors of its state_dict, first {bad[0]}"
            )


def _skip_exception_checkpoint(trainer: L.Trainer, *_: Any, **__: Any) -> None:
    log.warning("not saving a checkpoint on this exception: the weights are not finite")
