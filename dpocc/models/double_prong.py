"""The double-prong network (paper, III-C; docs/decisions.md, "Double prong").

The input eOGMs are split by the dynamic mask ``M_d`` into static eOGMs ``m * (1 - M_d)`` and
dynamic eOGMs ``m * M_d`` (:func:`dpocc.evidential.split_static_dynamic`). A static prong, PredNet
with stack sizes ``(2, 48, 96)``, predicts the static eOGMs; a dynamic prong, PredNet ``(2, 48)``
with a 2-dilated second layer, predicts the dynamic eOGMs. The two predictions of the same frame are
fused with Dempster's rule (:func:`dpocc.evidential.combine`) into the full eOGM prediction.

Parameters: static prong 1,603,198, dynamic prong 275,518, total 1,878,716 (docs/decisions.md,
"Parameter counts").

The network returns the unnormalized fusion (the numerators of Dempster's rule without the
division by ``1 - K``, on which the paper trains "for training stability") and the conflict
``K``; evaluation renormalizes it (``dpocc.evidential.renormalize(prediction.masses,
prediction.conflict)``, done by :class:`dpocc.forecaster.OccupancyForecaster`). Both are valid
masses.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor

from dpocc.evidential import combine, split_static_dynamic
from dpocc.models.base import Forecaster, Prediction
from dpocc.models.prednet import PredNet

__all__ = ["DoubleProng"]


class DoubleProng(Forecaster):
    """Static and dynamic PredNet prongs fused with Dempster's rule.

    Args:
        static_stack_sizes, dynamic_stack_sizes: ``stack_sizes`` of the two prongs
            (``(2, 48, 96)`` and ``(2, 48)``).
        static_r_stack_sizes, dynamic_r_stack_sizes: their ``r_stack_sizes`` (None: equal to
            the stack sizes).
        static_dilation, dynamic_dilation: per-layer dilation of each prong (the dynamic
            prong's second layer is 2-dilated); see :mod:`dpocc.models.prednet` for
            which convolutions it applies to.
        kernel_size: filter size of every convolution (3).
        channels_last, return_errors, checkpoint, output: passed to both prongs (see
            :class:`PredNet`). With the default residual head each prong starts by repeating
            its own latest input, so the untrained fusion is persistence of the full eOGM.
        dynamic_output: the dynamic prong's output head when it differs from ``output``
            (None: ``output``), to compare the heads on the dynamic prong alone
            (docs/double_prong.md, "Output head").

    Attributes:
        static_prong, dynamic_prong: the two :class:`PredNet` s.
        prong_layers: ``{"static": L_s, "dynamic": L_d}``: :attr:`Prediction.errors` holds the
            static prong's ``L_s`` layers followed by the dynamic prong's ``L_d`` layers.
    """

    needs_mask = True
    has_dynamic_output = True

    def __init__(
        self,
        static_stack_sizes: Sequence[int] = (2, 48, 96),
        dynamic_stack_sizes: Sequence[int] = (2, 48),
        static_r_stack_sizes: Sequence[int] | None = None,
        dynamic_r_stack_sizes: Sequence[int] | None = None,
        static_dilation: int | Sequence[int] = 1,
        dynamic_dilation: int | Sequence[int] = (1, 2),
        kernel_size: int = 3,
        channels_last: bool = True,
        return_errors: bool = True,
        checkpoint: bool = False,
        output: str = "residual",
        dynamic_output: str | None = None,
    ) -> None:
        super().__init__()
        common = {
            "kernel_size": kernel_size,
            "channels_last": channels_last,
            "return_errors": return_errors,
            "checkpoint": checkpoint,
            "output": output,
        }
        self.static_prong = PredNet(
            static_stack_sizes, static_r_stack_sizes, static_dilation, **common
        )
        if dynamic_output is not None:
            common["output"] = dynamic_output
        self.dynamic_prong = PredNet(
            dynamic_stack_sizes, dynamic_r_stack_sizes, dynamic_dilation, **common
        )
        self.downsampling = math.lcm(
            self.static_prong.downsampling, self.dynamic_prong.downsampling
        )
        self.prong_layers = {
            "static": self.static_prong.n_layers,
            "dynamic": self.dynamic_prong.n_layers,
        }

    def forward(
        self,
        masses: Tensor,
        mask: Tensor | None = None,
        *,
        extrap_start: int | None = None,
    ) -> Prediction:
        """Predict full, static and dynamic eOGMs.

        Args:
            masses: ``(B, T, 2, H, W)`` full input eOGMs.
            mask: ``(B, T, H, W)`` binary dynamic mask (bool or 0/1 values).
            extrap_start: None (teacher forcing) or the first step whose input is replaced by
                the model's prediction; each prong feeds back its own prong prediction.

        Returns:
            :class:`Prediction` with ``masses`` (fused), ``static``, ``dynamic`` (the prongs,
            ``(B, T, 2, H, W)``), ``conflict`` ``(B, T, H, W)`` and ``errors`` (static layers,
            then dynamic layers; None when ``return_errors`` is off).
        """
        self.check_inputs(masses, mask, extrap_start)
        if not mask.dtype == torch.bool:
            binary = (mask == 0) | (mask == 1)
            if not bool(binary.all()):
                bad = mask[~binary][0].item()
                raise ValueError(f"DoubleProng: mask must be binary (0 or 1), found value {bad}")
        static_in, dynamic_in = split_static_dynamic(masses, mask)
        static = self.static_prong(static_in, extrap_start=extrap_start)
        dynamic = self.dynamic_prong(dynamic_in, extrap_start=extrap_start)
        fused, k = combine(static.masses, dynamic.masses, normalize=False, return_conflict=True)
        errors = None
        if static.errors is not None and dynamic.errors is not None:
            errors = [*static.errors, *dynamic.errors]
        return Prediction(
            masses=fused,
            static=static.masses,
            dynamic=dynamic.masses,
            conflict=k,
            errors=errors,
        )
