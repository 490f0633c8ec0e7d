"""What each prong of the double prong does: the signals logged in every double-prong run.

Validation accumulates, over the predicted frames of every window, on the target's dynamic
cells (``M_d = 1`` in the target frame):

* ``dynamic_error``: the dynamic prong's own mean absolute mass error there,
  ``sum_A |m(A) - m_hat_d(A)|`` per cell (A in {O, F}), against
* ``dynamic_persistence_error``: the same error of the dynamic persistence of its input (the
  dynamic eOGM of the latest frame the network was given: frame ``t - 1`` under teacher
  forcing, frame ``extrap_start - 1`` when extrapolating), the no-skill level the prong must
  beat to be moving mass;
* ``conflict``: the mean Dempster conflict ``K`` between the two prongs;
* ``fused_p_occupied``: the mean pignistic p(O) of the normalized fusion, beside
  ``target_p_occupied``, the target's;
* ``loss_full`` and ``loss_dynamic``: the loss terms ``L_f`` and ``L_d``
  (:func:`dpocc.losses.forecast_loss`), window means.

Training logs the gradient norm reaching each prong's parameters at every step
(:func:`prong_grad_norms`). All values are unitless (masses, probabilities, their errors).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from dpocc.evidential import pignistic, renormalize, split_static_dynamic

__all__ = ["PRONG_SIGNALS", "ProngDiagnostics", "prong_grad_norms"]

PRONG_SIGNALS = (
    "dynamic_error",
    "dynamic_persistence_error",
    "conflict",
    "fused_p_occupied",
    "target_p_occupied",
    "loss_full",
    "loss_dynamic",
)


class ProngDiagnostics:
    """Sums of the double-prong signals over an epoch's windows (module docstring)."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self._cells = 0.0
        self._windows = 0
        self._sums = dict.fromkeys(PRONG_SIGNALS, 0.0)

    @torch.no_grad()
    def update(
        self,
        masses: Tensor,
        mask: Tensor,
        pred: Any,
        first_target: int,
        extrap_start: int | None,
        losses: dict[str, Tensor],
    ) -> None:
        """Add one batch.

        Args:
            masses: ``(B, T, 2, H, W)`` input windows (the targets of the predicted frames).
            mask: ``(B, T, H, W)`` dynamic masks.
            pred: the double prong's :class:`dpocc.models.Prediction` of the windows
                (unnormalized fusion, conflict, both prongs).
            first_target: first predicted frame index.
            extrap_start: None (teacher forcing) or the first extrapolated frame.
            losses: ``loss_full`` and ``loss_dynamic`` of the batch (window means).
        """
        s = slice(first_target, None)
        target = masses[:, s].float()
        m_d = mask[:, s].float()
        dyn_target = target * m_d.unsqueeze(2)
        _, dyn_input = split_static_dynamic(masses.float(), mask.float())
        if extrap_start is None:
            base = dyn_input[:, first_target - 1 : -1]
        else:
            base = dyn_input[:, extrap_start - 1 : extrap_start].expand_as(dyn_target)
        cells = m_d.sum()
        dyn_pred = pred.dynamic[:, s].float()
        fused = renormalize(pred.masses[:, s].float(), pred.conflict[:, s].float())

        def on_dynamic(x: Tensor) -> float:
            return float((x * m_d).sum())

        add = self._sums
        add["dynamic_error"] += on_dynamic((dyn_target - dyn_pred).abs().sum(2))
        add["dynamic_persistence_error"] += on_dynamic((dyn_target - base).abs().sum(2))
        add["conflict"] += on_dynamic(pred.conflict[:, s].float())
        add["fused_p_occupied"] += on_dynamic(pignistic(fused))
        add["target_p_occupied"] += on_dynamic(pignistic(target))
        b = masses.shape[0]
        add["loss_full"] += float(losses["loss_full"]) * b
        add["loss_dynamic"] += float(losses["loss_dynamic"]) * b
        self._cells += float(cells)
        self._windows += b

    def compute(self) -> dict[str, float]:
        """The epoch's means: per dynamic cell for the cell signals, per window for the losses
        (NaN where there was no dynamic cell or no window), and ``dynamic_cells``."""
        out: dict[str, float] = {}
        for name, total in self._sums.items():
            per = self._windows if name.startswith("loss") else self._cells
            out[name] = total / per if per else float("nan")
        out["dynamic_cells"] = self._cells
        return out


def prong_grad_norms(net: nn.Module) -> dict[str, float]:
    """L2 norms of the gradients on the static and the dynamic prong's parameters (0 where
    none has a gradient yet); ``net`` has ``static_prong`` and ``dynamic_prong``."""
    out = {}
    for name in ("static", "dynamic"):
        grads = [p.grad for p in getattr(net, f"{name}_prong").parameters() if p.grad is not None]
        norm = torch.linalg.vector_norm(torch.stack([g.norm() for g in grads])) if grads else 0
        out[f"grad_norm_{name}"] = float(norm)
    return out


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
