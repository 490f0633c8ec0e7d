"""benchmarks/gpu_check.py (`make gpu-check`): its CPU path, tiny, and its parts."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "benchmarks" / "gpu_check.py"


def _load():
    spec = importlib.util.spec_from_file_location("gpu_check", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_cpu_path_runs_every_part_and_writes_its_record(tmp_path):
    out = tmp_path / "gc"
    res = subprocess.run(
        [sys.executable, str(SCRIPT), "--device", "cpu", "--quick", "--out", str(out)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    lines = res.stdout.splitlines()
    rec = json.loads((out / "gpu_check.json").read_text())
    assert rec["ok"] is True and rec["device"] == "cpu" and rec["quick"] is True
    # a line per network and case, with its time and peak memory
    for model in ("double_prong", "prednet", "predrnnpp", "mim"):
        steps = rec["steps"][model]
        assert {k.split("/")[0] for k in steps} == {"one_step", "recursive", "eval"}
        off, on = steps["one_step/checkpoint=off"], steps["one_step/checkpoint=on"]
        assert off["seconds"] > 0 and on["seconds"] > 0
        assert on["peak_bytes"] < off["peak_bytes"]  # checkpointing stores less
        assert sum(ln.startswith(f"step  {model} ") for ln in lines) == 4
    assert rec["projection"]["total_seconds"] > 0
    assert rec["projection"]["epochs"] == 60 and rec["projection"]["train_steps_per_epoch"] == 125
    assert any(ln.startswith("projection  make paper") for ln in lines)
    assert rec["train"]["steps"] == 12 and len(rec["train"]["losses"]) == 12
    assert any(ln.startswith("train  double_prong  12 steps") for ln in lines)
    assert set(rec["evaluate"]["differences"]) == {"mse", "dynamic_mse", "dynamic_cell_mse", "is"}
    assert all(d["ok"] for d in rec["evaluate"]["differences"].values())
    assert (out / "gpu_check.txt").read_text().splitlines() == [
        ln for ln in lines if ln.split("  ")[0].split(" ")[0] in _PREFIXES
    ]


_PREFIXES = {"gpu-check", "lines:", "cuda-tests", "step", "projection", "train", "evaluate"}


def test_loss_trend_and_live_bytes():
    gc = _load()
    t = gc.loss_trend([5.0] * 10 + [4.0] * 10)
    assert t["falls"] and t["judged"] and (t["first"], t["last"]) == (5.0, 4.0)
    t = gc.loss_trend([1.0, 2.0, 3.0])
    assert not t["judged"] and not t["falls"]
    x = torch.randn(256, 256, requires_grad=True)  # 256 KiB
    with gc.LiveBytes() as live:
        y = (x * 2).relu().sum()
        y.backward()
    assert live.peak == 2 * x.numel() * 4 + 8  # x * 2 and relu's saved output, alive at once
    with gc.saved_tensor_bytes() as saved:
        (x * 2).relu().sum()
    assert saved["bytes"] == x.numel() * 4  # relu saves its output
