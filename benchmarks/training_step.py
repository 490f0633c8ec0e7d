"""One training step of a network as ``python -m dpocc.train`` builds it (shared by benchmarks).

Imported by ``bench_speedup.py`` (in child processes running older source trees too, so it
uses only the API every version has) and ``bench_peak.py``.
"""

from __future__ import annotations

from collections.abc import Callable

import torch


def build_training_step(
    model: str, size: str, stage: str, grid: int, batch: int, experiment: str | None = None
) -> tuple[Callable[[], float], str, torch.nn.Module]:
    """The training step of ``model`` at size preset ``size`` in ``stage`` on a ``grid x grid``
    grid with ``batch`` windows of the stage's length, with ``experiment=<experiment>`` when
    given (``cpu_study``: the settings of the CPU study and the sweeps).

    The LightningModule comes from Hydra's composition of ``train.yaml`` and
    ``hydra.utils.instantiate`` of its ``module`` group, as in training; the batch is random
    valid masses ``(batch, T, 2, grid, grid)`` with a 5 % dynamic mask, the same for every call.

    Returns:
        ``(step, precision, network)``: ``step()`` runs forward, loss, backward and Adam once
        (under bf16 autocast when the trainer config's precision resolves to bf16 on this CPU)
        and returns the loss; ``precision`` is that resolved value.
    """
    from hydra import compose, initialize_config_module
    from hydra.utils import instantiate
    from omegaconf import open_dict

    with initialize_config_module("dpocc.conf", version_base=None):
        overrides = [f"model={model}", f"size={size}", f"stage={stage}"]
        cfg = compose(
            "train", overrides=overrides + ([f"experiment={experiment}"] * bool(experiment))
        )
    with open_dict(cfg):
        cfg.data.batch_size = batch
    with open_dict(cfg):
        for key in ("height", "width"):
            if key in cfg.model:
                cfg.model[key] = grid
    precision = str(cfg.trainer.precision)
    try:  # versions that choose the precision from the machine
        from dpocc.precision import resolve_precision

        precision = str(resolve_precision(precision, "cpu"))
    except ImportError:
        pass
    module = instantiate(cfg.module, _recursive_=False)
    opt = module.configure_optimizers()
    opt = opt["optimizer"] if isinstance(opt, dict) else opt
    t_len = int(cfg.stage.sequence_length)
    g = torch.Generator().manual_seed(0)
    occ = (torch.rand(batch, t_len, grid, grid, generator=g) < 0.2).float() * 0.9
    seen = torch.rand(batch, t_len, grid, grid, generator=g) < 0.8
    data = {
        "masses": torch.stack([occ, (1 - occ / 0.9) * 0.8 * seen], 2),
        "mask": (torch.rand(batch, t_len, grid, grid, generator=g) < 0.05).float(),
    }
    bf16 = precision.startswith("bf16")

    def step() -> float:
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            loss, _ = module._loss(data)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        return float(loss.detach())

    return step, precision, module.net
