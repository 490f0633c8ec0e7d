"""What each prong of a trained double prong does, on a split of a dataset.

    python -m dpocc.prongs <run dir> --out prongs.png   # one window, drawn
    python -m dpocc.prongs <run dir> --signals          # the prong signals over the test split

The picture shows one window's static-prong, dynamic-prong and fused (Dempster) predictions and
the target's dynamic part at 0.1 / 0.5 / 1.0 / 1.5 s. ``--signals`` prints the signals that
training logs on validation (:mod:`dpocc.prong_signals`), computed over the split with the
paper's recursive protocol (5 inputs).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch

from dpocc.evidential import renormalize, split_static_dynamic

__all__ = ["main", "prong_figure", "run_prong_signals"]


def _load(run_dir: Path, data_root: str | None, split: str) -> tuple[Any, Any]:
    """The best checkpoint's LightningModule of a double-prong run, and the split's windows."""
    from omegaconf import OmegaConf

    from dpocc import rundir
    from dpocc.errors import ConfigError
    from dpocc.forecaster import load_forecaster
    from dpocc.shards import ShardDataset

    cfg = OmegaConf.load(run_dir / rundir.CONFIG)
    ckpt = rundir.find_checkpoint(run_dir, "best")
    module = load_forecaster(ckpt)
    if not getattr(module.net, "has_dynamic_output", False):
        raise ConfigError(f"{run_dir}: a {type(module.net).__name__} run has no prongs to draw")
    module.eval()
    return module, ShardDataset(data_root or str(cfg.data.root), split)


def run_prong_signals(
    run_dir: str | Path,
    *,
    data_root: str | None = None,
    split: str = "test",
    extrap_start: int = 5,
    batch_size: int = 8,
) -> dict[str, float]:
    """The prong signals (:class:`dpocc.prong_signals.ProngDiagnostics`) of a double-prong
    run's best checkpoint over every window of ``split``, frames from ``extrap_start`` on
    predicted recursively."""
    from dpocc.losses import forecast_loss
    from dpocc.prong_signals import ProngDiagnostics

    module, ds = _load(Path(run_dir), data_root, split)
    signals = ProngDiagnostics()
    with torch.no_grad():
        for start in range(0, len(ds), batch_size):
            items = [ds[i] for i in range(start, min(start + batch_size, len(ds)))]
            masses = torch.stack([it["masses"] for it in items])
            mask = torch.stack([it["mask"] for it in items])
            pred = module.net(masses, mask, extrap_start=extrap_start)
            s = slice(extrap_start, None)
            terms = forecast_loss(
                masses[:, s],
                mask[:, s],
                pred.masses[:, s],
                pred.dynamic[:, s],
                alpha=module.alpha,
                dynamic_cells=module.dynamic_cells,
            )
            losses = {"loss_full": terms.full, "loss_dynamic": terms.dynamic}
            signals.update(masses, mask, pred, extrap_start, extrap_start, losses)
    return signals.compute()


def prong_figure(
    run_dir: str | Path,
    out: str | Path,
    *,
    data_root: str | None = None,
    index: int | None = None,
    split: str = "test",
    extrap_start: int = 5,
) -> int:
    """Draw one window's static-prong, dynamic-prong and fused predictions of a double-prong run
    at 0.1 / 0.5 / 1.0 / 1.5 s (:func:`dpocc.viz.figure3`'s layout) into ``out``.

    Args:
        run_dir: a training run directory of the double prong (its best checkpoint is used).
        out: the PNG to write.
        data_root: dataset directory; default the run's ``data.root``.
        index: window of ``split``; default the window with the most dynamic cells in its
            predicted frames (a moving vehicle).
        split: ``test`` or ``val``.
        extrap_start: first recursively predicted frame (5: five inputs).

    Returns:
        The window index drawn.
    """
    from dpocc.viz import figure3

    module, ds = _load(Path(run_dir), data_root, split)
    if index is None:
        counts = [float(ds[i]["mask"][extrap_start:].sum()) for i in range(len(ds))]
        index = max(range(len(ds)), key=counts.__getitem__)
    item = ds[index]
    with torch.no_grad():
        pred = module.net(item["masses"][None], item["mask"][None], extrap_start=extrap_start)
    s = slice(extrap_start, None)
    fused = renormalize(pred.masses, pred.conflict)[0, s]
    fig = figure3(
        item["masses"][:extrap_start],
        item["masses"][s],
        {
            "static prong": pred.static[0, s],
            "dynamic prong": pred.dynamic[0, s],
            "fused (Dempster)": fused,
            "target's dynamic part": split_static_dynamic(item["masses"], item["mask"])[1][s],
        },
        path=Path(out),
    )
    import matplotlib.pyplot as plt

    plt.close(fig)
    return index


def main(argv: list[str] | None = None) -> None:
    import argparse

    from dpocc.errors import one_line_errors

    p = argparse.ArgumentParser(
        prog="python -m dpocc.prongs",
        description="Draw a double-prong run's static, dynamic and fused predictions of a window.",
    )
    p.add_argument("run_dir", help="a double-prong training run directory")
    p.add_argument("--out", help="PNG to write: one window's predictions")
    p.add_argument("--signals", action="store_true", help="print the signals over the split")
    p.add_argument("--data-root", help="dataset directory (default: the run's data.root)")
    p.add_argument("--index", type=int, help="window (default: the most dynamic cells)")
    p.add_argument("--split", default="test", choices=["test", "val"])
    args = p.parse_args(argv)
    if not args.out and not args.signals:
        p.error("nothing to do: give --out PNG and/or --signals")
    with one_line_errors("dpocc.prongs"):
        if args.signals:
            signals = run_prong_signals(args.run_dir, data_root=args.data_root, split=args.split)
            print(json.dumps(signals, indent=1))
        if args.out:
            index = prong_figure(
                args.run_dir, args.out, data_root=args.data_root, index=args.index, split=args.split
            )
            print(f"{args.out}: window {index} of the {args.split} split")


if __name__ == "__main__":
    main()
