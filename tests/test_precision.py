"""trainer.precision: auto, chosen from the CPU's flags or the GPU."""

from __future__ import annotations

import torch

from dpocc import precision
from dpocc.precision import cpu_bf16_flags, resolve_precision

AMX = "processor\t: 0\nflags\t\t: fpu sse avx2 avx512f avx512_bf16 amx_bf16 amx_tile\n"
ZEN3 = "processor\t: 0\nflags\t\t: fpu sse avx avx2 fma f16c\n"


def test_flags_are_read_from_cpuinfo():
    assert cpu_bf16_flags(AMX) == ["amx_bf16", "avx512_bf16"]
    assert cpu_bf16_flags(ZEN3) == []
    assert cpu_bf16_flags("no flags line here") == []


def test_auto_on_cpu_follows_the_flags(monkeypatch):
    monkeypatch.setattr(precision, "cpu_bf16_flags", lambda: ["amx_bf16"])
    assert resolve_precision("auto", "cpu") == "bf16-mixed"
    monkeypatch.setattr(precision, "cpu_bf16_flags", lambda: [])
    assert resolve_precision("auto", "cpu") == "32-true"


def test_auto_on_gpu_follows_bf16_support(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda *a, **k: False)
    assert resolve_precision("auto", "gpu") == "32-true"
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda *a, **k: True)
    assert resolve_precision("auto", "cuda") == "bf16-mixed"


def test_explicit_values_pass_through():
    for value in ("32-true", "bf16-mixed", "16-mixed", 32):
        assert resolve_precision(value, "cpu") == value
