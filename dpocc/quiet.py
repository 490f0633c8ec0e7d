"""Silence what Lightning prints on every run that is not about the run (issue 12).

Each filter matches one message by its text and, for warnings, the module that triggers it;
nothing else is filtered, so a warning about the run itself still shows.
"""

from __future__ import annotations

import logging
import warnings
from typing import Any

from lightning.pytorch.callbacks import ModelSummary

__all__ = ["ParameterSummary", "quiet_lightning"]

_log = logging.getLogger("lightning.pytorch.callbacks.model_summary")


class ParameterSummary(ModelSummary):
    """Lightning's table of the network's layers without its FLOPs column and "Total Flops"
    line (0 for every layer: Lightning counts FLOPs only with an example input, which these
    networks do not declare; the report's cost columns give the real FLOPs), and with the
    parameter totals exact (``212,156`` rather than ``212 K``)."""

    @staticmethod
    def summarize(
        summary_data: list[tuple[str, list[str]]],
        total_parameters: int,
        trainable_parameters: int,
        model_size: float,
        total_training_modes: dict[str, int],
        total_flops: int = 0,
        **summarize_kwargs: Any,
    ) -> None:
        cols = [(name, values) for name, values in summary_data if name != "FLOPs"]
        widths = [max([len(name), *(len(str(v)) for v in values)]) for name, values in cols]
        rows = [" | ".join(f"{name:<{w}}" for (name, _), w in zip(cols, widths, strict=True))]
        rows.append("-" * (sum(widths) + 3 * len(cols)))
        for i in range(len(cols[0][1]) if cols else 0):
            cells = (f"{values[i]!s:<{w}}" for (_, values), w in zip(cols, widths, strict=True))
            rows.append(" | ".join(cells))
        rows.append("-" * (sum(widths) + 3 * len(cols)))
        frozen = total_parameters - trainable_parameters
        rows.append(f"{trainable_parameters:,} trainable parameters, {frozen:,} frozen")
        rows.append(f"{model_size:.3f} MB of parameters (fp32)")
        _log.info("\n" + "\n".join(rows))


class _DropLitLoggerTip(logging.Filter):
    """Also drops Lightning's note that it did not add its own summary beside
    :class:`ParameterSummary` (it says so on every run)."""

    def filter(self, record: logging.LogRecord) -> bool:
        text = str(record.msg)
        return "litlogger" not in text and "Skipping setting a default `ModelSummary`" not in text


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
