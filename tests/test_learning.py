"""A short training at the demo's settings learns, for every network (slow: about 3 minutes).

The demo's own preset (``dpocc/conf/pipeline/demo.yaml``: grid, network widths) and training
settings (``experiment=demo``: Adam, learning rate, batch size) on a small simulated dataset. Each
network trains stage 1 for a few tens of steps; its loss on fixed training windows must fall
below that of its start (persistence) and its prediction must beat the vacuous one. Before the
residual output head, PredNet and PredRNN++ ended at the vacuous mass (docs/models.md, "Output
head").
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from dpocc import evidential
from dpocc.forecaster import OccupancyForecaster
from dpocc.shards import ShardDataset
from dpocc.train import build

CONF = Path(__file__).resolve().parents[1] / "dpocc" / "conf"
PRESET = OmegaConf.load(CONF / "pipeline" / "demo.yaml")
STEPS = 24

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def demo_data(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("demo_data")
    overrides = [o for o in PRESET.generate if not o.startswith(("source.num_segments", "dataset"))]
    cmd = [sys.executable, "-m", "dpocc.generate", *overrides, f"out_dir={out}", "progress=false"]
    cmd += ["source.num_segments=3", "source.frames_per_segment=50", "workers=0"]
    cmd += ["dataset.split.fractions={train:0.34,val:0.33,test:0.33}"]
    subprocess.run(cmd, check=True, capture_output=True)
    return out


def _module(model: str, data: Path) -> OccupancyForecaster:
    overrides = [
        *PRESET.train,
        f"model={model}",
        "stage=one_step",
        f"data.root={data}",
        "run_dir=/tmp/unused",
        *PRESET.model_overrides.get(model, []),
    ]
    with initialize_config_dir(str(CONF), version_base="1.3"):
        cfg = compose("train", overrides=overrides)
    assert cfg.model.output == "residual"
    _, module, _ = build(cfg)  # the training command's own construction
    return module


def _batch(ds: ShardDataset, indices) -> dict[str, torch.Tensor]:
    items = [ds[i % len(ds)] for i in indices]
    return {k: torch.stack([it[k] for it in items]) for k in ("masses", "mask")}


def _mse(module: OccupancyForecaster, batch: dict[str, torch.Tensor], pred: torch.Tensor) -> float:
    target = evidential.pignistic(batch["masses"][:, 1:])
    return float((evidential.pignistic(pred) - target).square().mean())


@pytest.mark.parametrize("model", ["double_prong", "prednet", "predrnnpp", "mim", "simvp", "tau"])
def test_short_demo_training_learns(demo_data, model):
    torch.manual_seed(0)
    torch.set_num_threads(1)
    train, val = ShardDataset(demo_data, "train"), ShardDataset(demo_data, "val")
    module = _module(model, demo_data)
    opt = module.configure_optimizers()
    gen = torch.Generator().manual_seed(0)
    probe = _batch(train, range(0, len(train), max(1, len(train) // 8)))  # fixed windows
    with torch.no_grad():
        before = module._loss(probe)[0].item()  # the residual head starts at persistence
    for _ in range(STEPS):
        batch = _batch(train, torch.randint(len(train), (4,), generator=gen).tolist())
        loss, _ = module._loss(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        after = module._loss(probe)[0].item()
    assert after < before, (before, after)
    held_out = _batch(val, range(0, len(val), max(1, len(val) // 4)))
    with torch.no_grad():
        pred = module.predict_masses(held_out)
    vacuous_cells = (pred.sum(dim=2) < 1e-3).float().mean().item()
    assert vacuous_cells < 0.5
    assert _mse(module, held_out, pred) < _mse(module, held_out, torch.zeros_like(pred))
