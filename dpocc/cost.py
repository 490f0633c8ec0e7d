"""What a prediction costs: parameters, FLOPs per predicted window, windows per second.

:mod:`dpocc.evaluate` measures these on the windows it scores and writes them into the result
JSON as a ``cost`` object (:func:`cost_record`); :mod:`dpocc.report` and :mod:`dpocc.sweeps`
print them beside the metrics (:func:`cost_cells`, :func:`cost_note`), as OpenSTL's tables do.

- FLOPs: :class:`torch.utils.flop_counter.FlopCounterMode` over one forward pass of one window
  (batch 1) in the evaluation protocol, counted once. The counter sees matrix products and
  convolutions (a multiply-add is 2 FLOPs), not elementwise operations, so it is the figure
  OpenSTL and the papers quote. The baselines run NumPy or copies the counter does not see: 0.
- Windows per second: the scored windows divided by the seconds spent inside the forward pass
  alone (the network's, or the baseline's function), summed over the evaluation's batches with
  :func:`time.perf_counter` (CUDA synchronized at both ends), metric time excluded. It depends on
  the machine, its thread count, the batch size and how busy the machine was; the record names
  them.
"""

from __future__ import annotations

import math
import platform
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import lightning as L
import torch
from torch.utils.flop_counter import FlopCounterMode

__all__ = [
    "CostMeter",
    "ForwardTimer",
    "cost_cells",
    "cost_note",
    "cost_record",
    "count_flops",
    "cpu_name",
    "device_name",
    "format_parameters",
    "format_significant",
]


def cpu_name() -> str:
    """The CPU's model name (``/proc/cpuinfo``), else :func:`platform.processor`."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def device_name(device: torch.device | str) -> str:
    """The machine's name for ``device``: the CUDA device's name, else the CPU's model."""
    device = torch.device(device)
    if device.type == "cuda":
        return torch.cuda.get_device_name(device)
    return cpu_name()


def count_flops(fn: Callable[..., Any], *args: Any, **kwargs: Any) -> int:
    """FLOPs of one call ``fn(*args, **kwargs)`` (no gradients), as
    :class:`~torch.utils.flop_counter.FlopCounterMode` counts them (convolutions and matrix
    products; 2 per multiply-add)."""
    with torch.no_grad(), FlopCounterMode(display=False) as counter:
        fn(*args, **kwargs)
    return int(counter.get_total_flops())


class ForwardTimer:
    """Sums the seconds spent in calls of a function and the windows they predicted.

    ``timer.wrap(fn)`` returns ``fn`` timed: each call adds its wall time
    (:func:`time.perf_counter`, with :func:`torch.cuda.synchronize` before and after when
    ``cuda``) to :attr:`seconds` and the leading dimension of its first tensor argument (the
    batch's windows) to :attr:`windows`.
    """

    def __init__(self, cuda: bool = False) -> None:
        self.cuda = cuda
        self.seconds = 0.0
        self.windows = 0

    def wrap(self, fn: Callable[..., Any]) -> Callable[..., Any]:
        def timed(*args: Any, **kwargs: Any) -> Any:
            first = next((a for a in (*args, *kwargs.values()) if torch.is_tensor(a)), None)
            if self.cuda:
                torch.cuda.synchronize()
            t0 = time.perf_counter()
            out = fn(*args, **kwargs)
            if self.cuda:
                torch.cuda.synchronize()
            self.seconds += time.perf_counter() - t0
            self.windows += int(first.shape[0]) if first is not None else 0
            return out

        return timed


def cost_record(
    parameters: int,
    flops_per_window: int,
    seconds: float,
    windows: int,
    device: torch.device | str,
    batch_size: int | None,
) -> dict[str, Any]:
    """The ``cost`` object of a result JSON.

    Args:
        parameters: the network's parameter count (0 for a baseline).
        flops_per_window: FLOPs of one forward pass of one window (:func:`count_flops`).
        seconds: seconds in the forward passes of the scored windows (:class:`ForwardTimer`).
        windows: the windows those passes predicted.
        device: where they ran.
        batch_size: windows per forward pass of the evaluation.

    Returns:
        ``{"parameters", "flops_per_window", "windows_per_second" (windows / s, None when
        nothing was timed), "forward_seconds", "windows", "batch_size", "device" ("cpu" or
        "cuda"), "machine" (CPU model or CUDA device name), "threads" (torch's intra-op
        threads), "torch"}``.
    """
    device = torch.device(device)
    return {
        "parameters": int(parameters),
        "flops_per_window": int(flops_per_window),
        "windows_per_second": windows / seconds if seconds > 0 and windows else None,
        "forward_seconds": float(seconds),
        "windows": int(windows),
        "batch_size": batch_size,
        "device": device.type,
        "machine": device_name(device),
        "threads": torch.get_num_threads(),
        "torch": torch.__version__,
    }


class CostMeter(L.Callback):
    """Measures a :class:`dpocc.forecaster.OccupancyForecaster`'s cost during ``trainer.test``.

    At the first test batch it counts the FLOPs of one forward pass of the batch's first window
    (``masses[:1]``, ``mask[:1]``) in the module's evaluation protocol; over every batch it times
    the module's forward pass alone (:class:`ForwardTimer`; the metrics run outside it).
    :meth:`record` gives the ``cost`` object (:func:`cost_record`).
    """

    def __init__(self) -> None:
        self.flops: int | None = None
        self.timer = ForwardTimer()
        self.device: torch.device = torch.device("cpu")
        self.batch_size: int | None = None
        self._forward: Callable[..., Any] | None = None

    def on_test_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self.device = pl_module.device
        self.timer = ForwardTimer(cuda=self.device.type == "cuda")
        self._forward = pl_module.forward
        pl_module.forward = self.timer.wrap(self._forward)  # an instance attribute, removed below

    def on_test_batch_start(
        self, trainer: L.Trainer, pl_module: L.LightningModule, batch: Any, batch_idx: int, *_: Any
    ) -> None:
        if self.flops is None and self._forward is not None:
            self.batch_size = int(batch["masses"].shape[0])
            self.flops = count_flops(self._forward, batch["masses"][:1], batch["mask"][:1])

    def on_test_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if "forward" in vars(pl_module):
            del pl_module.forward
        self._forward = None

    def record(self, module: torch.nn.Module) -> dict[str, Any] | None:
        """The ``cost`` of ``module`` (its ``net``'s parameters); None if nothing was tested."""
        if self.flops is None:
            return None
        parameters = sum(p.numel() for p in module.net.parameters())
        return cost_record(
            parameters,
            self.flops,
            self.timer.seconds,
            self.timer.windows,
            self.device,
            self.batch_size,
        )


# ---------------------------------------------------------------------------- formatting


def format_parameters(n: int | None) -> str:
    """A parameter count exactly, with thousands separators: ``212156`` -> ``212,156``."""
    return "" if n is None else f"{int(n):,}"


def format_significant(x: float | None, digits: int = 3) -> str:
    """``x`` to ``digits`` significant digits in fixed point, thousands separated
    (``0.0123``, ``12.3``, ``1,234``); ``0`` for zero, empty for None."""
    if x is None or not math.isfinite(x):
        return ""
    if x == 0:
        return "0"
    decimals = max(0, digits - 1 - math.floor(math.log10(abs(x))))
    return f"{x:,.{decimals}f}"


COST_HEAD = ("GFLOP/window", "windows/s")
COST_CSV_HEAD = (
    "flops_per_window",
    "windows_per_second",
    "cost_device",
    "cost_machine",
    "cost_threads",
    "cost_batch_size",
)


def _machine_key(cost: Mapping[str, Any]) -> str:
    return (
        f"{cost.get('machine', '?')} ({cost.get('device', '?')}, {cost.get('threads', '?')} "
        f"thread{'s' if cost.get('threads') != 1 else ''}, torch {cost.get('torch', '?')})"
    )


def machine_marks(costs: Sequence[Mapping[str, Any] | None]) -> dict[str, str]:
    """A mark per machine of ``costs`` (``""`` when there is one machine; ``a``, ``b``, ... in
    order of first appearance otherwise)."""
    keys = list(dict.fromkeys(_machine_key(c) for c in costs if c))
    if len(keys) <= 1:
        return dict.fromkeys(keys, "")
    return {k: chr(ord("a") + i) if i < 26 else str(i) for i, k in enumerate(keys)}


def cost_cells(cost: Mapping[str, Any] | None, marks: Mapping[str, str]) -> list[str]:
    """The Markdown cells ``GFLOP/window``, ``windows/s`` of a row (empty without ``cost``);
    the rate carries its machine's mark (:func:`machine_marks`) as ``[a]`` when there are
    several."""
    if not cost:
        return ["", ""]
    flops = cost.get("flops_per_window")
    rate = format_significant(cost.get("windows_per_second"))
    mark = marks.get(_machine_key(cost), "")
    return [
        format_significant(None if flops is None else flops / 1e9),
        f"{rate} [{mark}]" if rate and mark else rate,
    ]


def cost_csv(cost: Mapping[str, Any] | None) -> list[Any]:
    """The CSV values of :data:`COST_CSV_HEAD` (FLOPs and windows/s unscaled); empty without
    ``cost``."""
    if not cost:
        return [""] * len(COST_CSV_HEAD)
    return [
        cost.get("flops_per_window"),
        cost.get("windows_per_second"),
        cost.get("device"),
        cost.get("machine"),
        cost.get("threads"),
        cost.get("batch_size"),
    ]


def cost_note(costs: Sequence[Mapping[str, Any] | None], labels: Sequence[str]) -> str:
    """The footnote of the cost columns: what they are, the machine(s) that measured them (each
    with its rows when there are several) and the rows without a measurement."""
    marks = machine_marks(costs)
    text = (
        "params: the network's parameters, exactly. GFLOP/window: 1e9 FLOPs of one forward "
        "pass of one window (torch.utils.flop_counter: convolutions and matrix products, 2 per "
        "multiply-add; 0 for the baselines, whose NumPy and copies it does not see). "
        "windows/s: predicted windows per second of the forward pass alone over the scored "
        "windows (no metrics; batch sizes in the CSV)"
    )
    if not marks:
        text += "."
    elif len(marks) == 1:
        text += f", on {next(iter(marks))}."
    else:
        parts = []
        for key, mark in marks.items():
            rows = [
                lab for c, lab in zip(costs, labels, strict=True) if c and _machine_key(c) == key
            ]
            parts.append(f"[{mark}] {key}: {', '.join(rows)}")
        text += ", on several machines; " + "; ".join(parts) + "."
    missing = [lab for c, lab in zip(costs, labels, strict=True) if not c]
    if missing:
        text += (
            f" No cost for {', '.join(missing)}: evaluated before dpocc measured it "
            "(python -m dpocc.evaluate again to fill it)."
        )
    return text
