"""Does a network's output head stop passing gradients? Measured at the demo's settings.

    python benchmarks/bench_collapse.py --data outputs/demo/data          # all four, both heads
    python benchmarks/bench_collapse.py --data ... --models prednet --steps 60

For each network (at the demo's sizes, ``dpocc/conf/pipeline/demo.yaml``) and each output head
(``model.output=paper``: relu/clip of the raw output; ``residual``: log-mass corrections of the
latest frame), it runs the demo's stage-1 training (``experiment=demo``: Adam, its learning rate,
batch size and windows) for ``--steps`` optimizer steps and prints, at a few steps:

- ``loss``: the training loss of the step;
- ``zero-grad``: the fraction of the head's raw outputs (two channels, every scored cell and
  time step) whose gradient is exactly zero;
- ``vacuous``: the fraction of predicted cells with ``m(O) + m(F) < 1e-3``.

A network whose zero-grad fraction reaches 1 has stopped learning for good: no gradient reaches
any weight through its output.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from dpocc.data import OccupancyDataModule
from dpocc.forecaster import OccupancyForecaster
from dpocc.models import DoubleProng, PredNet
from dpocc.train import build as build_run

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "dpocc" / "conf"
MODELS = ("double_prong", "mim", "predrnnpp", "prednet")


def heads(net: torch.nn.Module) -> list[torch.nn.Module]:
    """The convolutions whose outputs the output head turns into masses."""
    if isinstance(net, DoubleProng):
        return [net.static_prong.ahat[0], net.dynamic_prong.ahat[0]]
    return [net.ahat[0] if isinstance(net, PredNet) else net.readout]


def build(model: str, output: str, data: Path) -> tuple[OccupancyForecaster, OccupancyDataModule]:
    preset = OmegaConf.load(CONF / "pipeline" / "demo.yaml")
    overrides = [
        *preset.train,
        f"model={model}",
        "stage=one_step",
        f"data.root={data}",
        f"model.output={output}",
        "run_dir=/tmp/unused",
        *preset.model_overrides.get(model, []),
    ]
    with initialize_config_dir(str(CONF), version_base="1.3"):
        cfg = compose("train", overrides=overrides)
    dm, module, _ = build_run(cfg)  # the training command's own construction
    dm.setup("fit")
    return module, dm


def run(model: str, output: str, data: Path, steps: int, report: set[int]) -> list[str]:
    torch.manual_seed(0)
    module, dm = build(model, output, data)
    opt = module.configure_optimizers()
    raw: list[torch.Tensor] = []

    def keep(_m, _a, out):
        if out.requires_grad:
            out.retain_grad()
            raw.append(out)

    for h in heads(module.net):
        h.register_forward_hook(keep)
    lines, step, t0 = [], 0, time.perf_counter()
    while step < steps:
        dm.trainer = None
        loader = dm.train_dataloader()
        loader.sampler.set_epoch(step)
        for batch in loader:
            raw.clear()
            pred = module(batch["masses"], batch["mask"])
            loss, _ = module._loss(batch, pred)
            opt.zero_grad()
            loss.backward()
            opt.step()
            step += 1
            if step in report or step == steps:
                first = 1 if isinstance(module.net, PredNet | DoubleProng) else 0
                per_head = len(raw) // len(heads(module.net))
                scored = [r.grad for k, r in enumerate(raw) if k % per_head >= first]
                zero = torch.cat([(g == 0).flatten() for g in scored]).float().mean().item()
                m = pred.masses[:, module.first_target :].detach()
                vac = (m.sum(dim=2) < 1e-3).float().mean().item()
                lines.append(
                    f"| {model} | {output} | {step} | {loss.item():.4f} | {zero:.3f} | {vac:.3f} |"
                )
            if step >= steps:
                break
    print(f"  {model} / {output}: {steps} steps in {time.perf_counter() - t0:.0f} s", flush=True)
    return lines


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--data", type=Path, default=ROOT / "outputs" / "demo" / "data")
    p.add_argument("--models", nargs="+", default=list(MODELS), choices=MODELS)
    p.add_argument("--outputs", nargs="+", default=["paper", "residual"])
    p.add_argument("--steps", type=int, default=36)
    p.add_argument("--threads", type=int, default=None, help="torch intra-op threads")
    args = p.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    report = {1, 2, 4, 8, 16, 36, 100, 200}
    rows = []
    for model in args.models:
        for output in args.outputs:
            rows += run(model, output, args.data, args.steps, report)
    print("\n| model | head | step | loss | zero-grad | vacuous |\n|---|---|---|---|---|---|")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
