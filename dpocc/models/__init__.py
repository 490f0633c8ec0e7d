"""Forecasting networks: PredNet, the double prong, PredRNN++ and MIM.

All are plain ``torch.nn`` modules sharing the :class:`Forecaster` interface::

    prediction = model(masses, mask, extrap_start=None)   # masses (B, T, 2, H, W)
    prediction.masses                                      # (B, T, 2, H, W)

Output index ``t`` is the estimate of frame ``t`` from frames ``< t``. See ``docs/models.md``;
the sources of their sizes and semantics are in docs/decisions.md, "Networks".
"""

from dpocc.models.base import (
    OUTPUTS,
    Forecaster,
    Prediction,
    compute_dtype,
    residual_masses,
    valid_masses,
)
from dpocc.models.double_prong import DoubleProng
from dpocc.models.mim import MIM
from dpocc.models.prednet import PredNet, hard_sigmoid
from dpocc.models.predrnnpp import PredRNNpp

__all__ = [
    "MIM",
    "OUTPUTS",
    "DoubleProng",
    "Forecaster",
    "PredNet",
    "PredRNNpp",
    "Prediction",
    "compute_dtype",
    "hard_sigmoid",
    "residual_masses",
    "valid_masses",
]
