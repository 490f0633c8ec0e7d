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
* ``oracle_conflict`` and ``oracle_p_occupied``: the conflict and the fused p(O) had the dynamic
  prong predicted the target's dynamic eOGM exactly (the static prong's prediction fused with
  it): what Dempster's rule leaves of a perfect dynamic prong where the static prong predicts
  the road ahead of a moving object as free;
* ``dynamic_mass_ratio``: the dynamic prong's total m(O) over the whole grid divided by the
  target's dynamic m(O) (1 for a prong that moves the objects' mass without losing any; below 1
  for one that fades them, which ``L_d``'s sum of absolute errors rewards over a wrong move);
* ``loss_full`` and ``loss_dynamic``: the loss terms ``L_f`` and ``L_d``
  (:func:`dpocc.losses.forecast_loss`), window means.

Training logs the gradient norm reaching each prong's parameters at every step
(:func:`prong_grad_norms`). All values are unitless (masses, probabilities, their errors).
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor, nn

from dpocc.evidential import combine, pignistic, renormalize, split_static_dynamic

__all__ = ["PRONG_SIGNALS", "ProngDiagnostics", "prong_grad_norms"]

PRONG_SIGNALS = (
    "dynamic_error",
    "dynamic_persistence_error",
    "conflict",
    "fused_p_occupied",
    "target_p_occupied",
    "oracle_conflict",
    "oracle_p_occupied",
    "dynamic_mass_ratio",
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
        self._target_mass = 0.0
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
        oracle, k = combine(pred.static[:, s].float(), dyn_target, return_conflict=True)
        add["oracle_conflict"] += on_dynamic(k)
        add["oracle_p_occupied"] += on_dynamic(pignistic(oracle))
        add["dynamic_mass_ratio"] += float(dyn_pred[:, :, 0].sum())
        self._target_mass += float(dyn_target[:, :, 0].sum())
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
            if name == "dynamic_mass_ratio":
                per = self._target_mass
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
