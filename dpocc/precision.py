"""The training precision chosen from what the machine can do (``trainer.precision: auto``).

bf16 autocast pays only where the hardware multiplies bf16 natively: on x86 CPUs with AMX or
AVX-512 BF16 it was 1.14-1.63x faster per training step than fp32, on one without them 2.5-3.8x
slower (docs/models.md, "Speed"). On CUDA it pays where the GPU supports bf16 (Ampere and
newer). ``auto`` resolves to ``bf16-mixed`` there and to ``32-true`` everywhere else; any other
value is Lightning's and passes through unchanged.
"""

from __future__ import annotations

from pathlib import Path

import torch

__all__ = ["cpu_bf16_flags", "resolve_precision"]

BF16_CPU_FLAGS = ("amx_bf16", "avx512_bf16")
"""``/proc/cpuinfo`` flags that mark native bf16 arithmetic on an x86 CPU."""


def cpu_bf16_flags(cpuinfo: str | None = None) -> list[str]:
    """The :data:`BF16_CPU_FLAGS` this CPU has (empty where it has none, or off Linux).

    Args:
        cpuinfo: the text of ``/proc/cpuinfo`` (read from the system when None).
    """
    if cpuinfo is None:
        try:
            cpuinfo = Path("/proc/cpuinfo").read_text()
        except OSError:
            return []
    for line in cpuinfo.splitlines():
        if line.startswith("flags"):
            flags = set(line.split(":", 1)[1].split())
            return [f for f in BF16_CPU_FLAGS if f in flags]
    return []


def resolve_precision(precision: str | int, accelerator: str) -> str | int:
    """Lightning's ``precision`` for ``trainer.precision`` on ``accelerator``.

    Args:
        precision: ``"auto"``, or any value Lightning takes (returned unchanged).
        accelerator: the trainer's accelerator: ``"cpu"``, ``"gpu"``, ``"cuda"`` or ``"auto"``.

    Returns:
        ``"bf16-mixed"`` for ``auto`` on a CPU with native bf16 (:func:`cpu_bf16_flags`) or on a
        CUDA device that supports bf16; ``"32-true"`` for ``auto`` elsewhere.
    """
    if precision != "auto":
        return precision
    on_gpu = accelerator in ("gpu", "cuda") or (accelerator == "auto" and torch.cuda.is_available())
    if on_gpu:
        return "bf16-mixed" if torch.cuda.is_bf16_supported() else "32-true"
    return "bf16-mixed" if cpu_bf16_flags() else "32-true"
