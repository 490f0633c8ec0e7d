"""The training loss against hand-computed values on a 2 x 2 grid (docs/decisions.md, "Loss")."""

import pytest
import torch

from dpocc.losses import forecast_loss


def _grid(o, f):
    return torch.tensor([o, f], dtype=torch.float64)  # (2, 2, 2)


TARGET = _grid([[0.8, 0.0], [0.2, 0.0]], [[0.1, 0.9], [0.6, 0.0]])
PRED = _grid([[0.6, 0.1], [0.2, 0.3]], [[0.2, 0.7], [0.4, 0.0]])
DYN = _grid([[0.5, 0.1], [0.0, 0.0]], [[0.3, 0.0], [0.0, 0.2]])
MASK = torch.tensor([[1.0, 0.0], [0.0, 0.0]], dtype=torch.float64)


def _batch(x):
    return x[None, None]  # (1, 1, 2, 2, 2)


def test_hand_computed_double_prong_loss():
    # L_f: channel O |err| = .2 .1 0 .3 -> mean .15; channel F .1 .2 .2 0 -> .125; avg .1375
    # L_d: O |M*m - m_d| = .3 .1 0 0 -> sum .4; F .2 0 0 .2 -> .4; avg .4
    terms = forecast_loss(_batch(TARGET), MASK[None, None], _batch(PRED), _batch(DYN), alpha=10)
    assert terms.full.item() == pytest.approx(0.1375)
    assert terms.dynamic.item() == pytest.approx(0.4)
    assert terms.total.item() == pytest.approx(0.4 + 10 * 0.1375)
    assert terms.masked is None


def test_time_average_and_masked_term():
    target = torch.stack([TARGET, TARGET])[None]  # (1, 2, 2, 2, 2)
    pred = torch.stack([PRED, TARGET])[None]  # second frame predicted perfectly
    mask = torch.stack([MASK, MASK])[None]
    terms = forecast_loss(target, mask, pred, None, alpha=2.0, masked_weight=3.0)
    assert terms.full.item() == pytest.approx(0.1375 / 2)
    # masked: M*(m - m_hat) = O .2, F .1 on the first frame, 0 on the second
    assert terms.masked.item() == pytest.approx(0.15 / 2)
    assert terms.total.item() == pytest.approx(2.0 * 0.1375 / 2 + 3.0 * 0.15 / 2)
    assert terms.dynamic is None


def test_bad_inputs_are_named():
    with pytest.raises(ValueError, match="prediction has shape"):
        forecast_loss(_batch(TARGET), MASK[None, None], _batch(PRED)[..., :1], None)
    with pytest.raises(ValueError, match="mask has shape"):
        forecast_loss(_batch(TARGET), MASK[None], _batch(PRED), None)
    with pytest.raises(ValueError, match="alpha must be >= 0"):
        forecast_loss(_batch(TARGET), MASK[None, None], _batch(PRED), None, alpha=-1)


def test_dynamic_cells_rescales_the_dynamic_sum_to_that_many_cells():
    """On a 2 x 2 grid a dynamic error of 0.5 in one cell and channel sums to 0.5 (per channel
    mean 0.25); rescaled to 16 cells it weighs 16 / 4 = 4 times as much."""
    target = torch.zeros(1, 1, 2, 2, 2)
    target[0, 0, 0, 0, 0] = 0.5
    mask = torch.zeros(1, 1, 2, 2)
    mask[0, 0, 0, 0] = 1
    zeros = torch.zeros_like(target)
    plain = forecast_loss(target, mask, zeros, zeros, alpha=0.0)
    scaled = forecast_loss(target, mask, zeros, zeros, alpha=0.0, dynamic_cells=16)
    assert float(plain.dynamic) == pytest.approx(0.25)
    assert float(scaled.dynamic) == pytest.approx(1.0)
    assert float(scaled.total) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="dynamic_cells"):
        forecast_loss(target, mask, zeros, zeros, dynamic_cells=0)
