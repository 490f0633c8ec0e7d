"""Forecasting networks: PredNet, the double prong, PredRNN++, MIM, SimVP (gSTA) and TAU.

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
from dpocc.models.simvp import TAU, SimVP

__all__ = [
    "MIM",
    "OUTPUTS",
    "TAU",
    "DoubleProng",
    "Forecaster",
    "PredNet",
    "PredRNNpp",
    "Prediction",
    "SimVP",
    "compute_dtype",
    "hard_sigmoid",
    "residual_masses",
    "valid_masses",
]
