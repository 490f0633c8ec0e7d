"""``python -m dpocc.prongs <run dir> --out prongs.png``: what each prong of a trained double prong
predicts for one window (the static prong, the dynamic prong, their Dempster fusion, the target's
dynamic part) at 0.1 / 0.5 / 1.0 / 1.5 s. The signals logged during training are in
:mod:`dpocc.prong_signals`.
"""

from __future__ import annotations

from pathlib import Path

import torch

from dpocc.evidential import renormalize, split_static_dynamic

__all__ = ["main", "prong_figure"]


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
    from omegaconf import OmegaConf

    from dpocc import rundir
    from dpocc.errors import ConfigError
    from dpocc.forecaster import OccupancyForecaster
    from dpocc.shards import ShardDataset
    from dpocc.viz import figure3

    run_dir = Path(run_dir)
    cfg = OmegaConf.load(run_dir / rundir.CONFIG)
    ckpt = rundir.find_checkpoint(run_dir, "best")
    module = OccupancyForecaster.load_from_checkpoint(ckpt, map_location="cpu", weights_only=False)
    if not getattr(module.net, "has_dynamic_output", False):
        raise ConfigError(f"{run_dir}: a {type(module.net).__name__} run has no prongs to draw")
    ds = ShardDataset(data_root or str(cfg.data.root), split)
    if index is None:
        counts = [float(ds[i]["mask"][extrap_start:].sum()) for i in range(len(ds))]
        index = max(range(len(ds)), key=counts.__getitem__)
    item = ds[index]
    module.eval()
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
    p.add_argument("--out", required=True, help="PNG to write")
    p.add_argument("--data-root", help="dataset directory (default: the run's data.root)")
    p.add_argument("--index", type=int, help="window (default: the most dynamic cells)")
    p.add_argument("--split", default="test", choices=["test", "val"])
    args = p.parse_args(argv)
    with one_line_errors("dpocc.prongs"):
        index = prong_figure(
            args.run_dir, args.out, data_root=args.data_root, index=args.index, split=args.split
        )
        print(f"{args.out}: window {index} of the {args.split} split")


if __name__ == "__main__":
    main()
