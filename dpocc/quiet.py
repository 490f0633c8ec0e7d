"""Silence what Lightning prints on every run that is not about the run (issue 12).

Each filter matches one message by its text and, for warnings, the module that triggers it;
nothing else is filtered, so a warning about the run itself still shows.
"""

from __future__ import annotations

import logging
import warnings

__all__ = ["quiet_lightning"]


class _DropLitLoggerTip(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return "litlogger" not in str(record.msg)


def quiet_lightning(resuming: bool = False) -> None:
    """Drop Lightning's advertisement for LitLogger (printed by every Trainer), the deprecation
    warning Lightning's own code triggers in torch 2.13 (``isinstance(treespec, LeafSpec)``,
    lightning/pytorch/utilities/_pytree.py, on every data loader) and, when ``resuming``, that
    the checkpoint directory is not empty (it holds the checkpoint being resumed)."""
    logger = logging.getLogger("lightning.pytorch.utilities.rank_zero")
    if not any(isinstance(f, _DropLitLoggerTip) for f in logger.filters):
        logger.addFilter(_DropLitLoggerTip())
    warnings.filterwarnings(
        "ignore",
        message=r".*isinstance\(treespec, LeafSpec\)` is deprecated",
        module=r"lightning\.pytorch\.utilities\._pytree",
    )
    if resuming:
        warnings.filterwarnings(
            "ignore",
            message=r"Checkpoint directory .* exists and is not empty",
            module=r"lightning\.pytorch\.callbacks\.model_checkpoint",
        )
