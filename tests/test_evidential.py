"""Property and hand-case tests of the Dempster-Shafer algebra.

The algebra is that of docs/decisions.md, "Evidential masses". The reference for Dempster's rule
is a power-set implementation written here: masses live on the subsets of {O, F} and every pair
of focal elements is intersected explicitly.
"""

from __future__ import annotations

import re

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from dpocc import evidential as ev
from dpocc.evidential import MassError

SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])

# --------------------------------------------------------------------------- strategies

_UNIT = st.one_of(st.sampled_from([0.0, 1.0, 0.5]), st.floats(0.0, 1.0, allow_nan=False, width=64))


@st.composite
def mass_arrays(draw, shape=None, max_certainty: float = 1.0) -> np.ndarray:
    """float64 masses ``shape + (2, H, W)`` with m(O) + m(F) <= max_certainty."""
    if shape is None:
        lead = draw(st.lists(st.integers(1, 3), min_size=0, max_size=2))
        h, w = draw(st.integers(1, 4)), draw(st.integers(1, 4))
        shape = (*lead, 2, h, w)
    n = int(np.prod(shape)) // 2
    u = np.array(draw(st.lists(_UNIT, min_size=n, max_size=n)), dtype=np.float64)
    v = np.array(draw(st.lists(_UNIT, min_size=n, max_size=n)), dtype=np.float64)
    # m(O) = u * c, m(F) = v * (1 - u) * c: every point of the (scaled) simplex is reachable.
    m_o = u * max_certainty
    m_f = v * (1.0 - u) * max_certainty
    spatial = (*shape[:-3], *shape[-2:])
    return np.stack([m_o.reshape(spatial), m_f.reshape(spatial)], axis=-3)


@st.composite
def mass_pair(draw, max_certainty: float = 1.0, count: int = 2) -> list[np.ndarray]:
    first = draw(mass_arrays(max_certainty=max_certainty))
    rest = [draw(mass_arrays(shape=first.shape, max_certainty=max_certainty))]
    rest += [draw(mass_arrays(shape=first.shape, max_certainty=max_certainty))
             for _ in range(count - 2)]  # fmt: skip
    return [first, *rest]


def t64(x: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(x)).to(torch.float64)


# ------------------------------------------------------------- brute-force reference

OCC, FREE = frozenset("O"), frozenset("F")
THETA = OCC | FREE
EMPTY = frozenset()


def _focal(m: np.ndarray) -> dict[frozenset, np.ndarray]:
    """Masses ``(..., 2, H, W)`` as a basic belief assignment over the subsets of {O, F}."""
    m_o, m_f = m[..., 0, :, :], m[..., 1, :, :]
    return {OCC: m_o, FREE: m_f, THETA: 1.0 - m_o - m_f}


def dempster_power_set(a: np.ndarray, b: np.ndarray, normalize: bool = True):
    """Dempster's rule by intersecting every pair of focal elements of a and b."""
    out: dict[frozenset, np.ndarray] = {s: 0.0 for s in (EMPTY, OCC, FREE, THETA)}
    for set_a, mass_a in _focal(a).items():
        for set_b, mass_b in _focal(b).items():
            out[set_a & set_b] = out[set_a & set_b] + mass_a * mass_b
    conflict = out[EMPTY]
    m_o, m_f = out[OCC], out[FREE]
    if normalize:
        with np.errstate(divide="ignore", invalid="ignore"):  # callers skip total conflict
            m_o, m_f = m_o / (1.0 - conflict), m_f / (1.0 - conflict)
    return np.stack(np.broadcast_arrays(m_o, m_f), axis=-3), np.asarray(conflict)


# --------------------------------------------------------------------- Dempster's rule


@SETTINGS
@given(mass_pair())
def test_combine_matches_power_set_reference(pair):
    a, b = pair
    ref, k_ref = dempster_power_set(a, b)
    assume(np.all(1.0 - k_ref > 1e-3))
    out, k = ev.combine(t64(a), t64(b), return_conflict=True)
    np.testing.assert_allclose(k.numpy(), k_ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(out.numpy(), ref, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(ev.conflict(t64(a), t64(b)).numpy(), k_ref, atol=1e-12)


@SETTINGS
@given(mass_pair())
def test_unnormalized_combination_matches_power_set(pair):
    a, b = pair
    ref, _ = dempster_power_set(a, b, normalize=False)
    out = ev.combine(t64(a), t64(b), normalize=False)
    np.testing.assert_allclose(out.numpy(), ref, rtol=0, atol=1e-12)


@SETTINGS
@given(mass_pair(max_certainty=0.9))
def test_combine_is_commutative(pair):
    a, b = map(t64, pair)
    torch.testing.assert_close(ev.combine(a, b), ev.combine(b, a), rtol=1e-12, atol=1e-12)


@SETTINGS
@given(mass_pair(max_certainty=0.9, count=3))
def test_combine_is_associative(triple):
    # With m(Θ) >= 0.1 in every input, 1 - K >= 0.1 at both steps: far from total conflict.
    a, b, c = map(t64, triple)
    left = ev.combine(ev.combine(a, b), c)
    right = ev.combine(a, ev.combine(b, c))
    torch.testing.assert_close(left, right, rtol=1e-9, atol=1e-9)


@SETTINGS
@given(mass_arrays())
def test_vacuous_is_the_identity(a):
    m = t64(a)
    vac = ev.vacuous(m.shape, dtype=torch.float64)
    assert torch.count_nonzero(vac) == 0
    torch.testing.assert_close(ev.combine(m, vac), m, rtol=0, atol=1e-12)
    torch.testing.assert_close(ev.combine(vac, m), m, rtol=0, atol=1e-12)
    assert torch.all(ev.conflict(m, vac) == 0)


@SETTINGS
@given(mass_pair(), st.sampled_from([torch.float32, torch.float64]))
def test_combination_stays_in_the_simplex(pair, dtype):
    a, b = (torch.from_numpy(x).to(dtype) for x in pair)
    tol = 1e-6 if dtype == torch.float32 else 1e-12
    for normalize in (True, False):
        out = ev.combine(a, b, normalize=normalize)
        assert torch.isfinite(out).all()
        assert out.min() >= -tol
        assert (out[..., 0, :, :] + out[..., 1, :, :]).max() <= 1.0 + tol


def test_simplex_holds_near_total_conflict_in_float32():
    # 1 - K computed by cancellation loses its digits here; the normalizer must not.
    g = torch.Generator().manual_seed(0)
    d = torch.rand(4, 20000, generator=g) * 1e-5
    a = torch.stack([1 - d[0] - d[1], d[0]]).view(2, 1, -1)
    b = torch.stack([d[2], 1 - d[2] - d[3]]).view(2, 1, -1)
    out = ev.combine(a, b)
    assert out.min() >= 0
    assert (out.sum(0) - 1).max() <= 1e-6
    again = ev.renormalize(ev.combine(a, b, normalize=False), ev.conflict(a, b))
    assert (again.sum(0) - 1).max() <= 1e-6


@SETTINGS
@given(mass_pair())
def test_normalized_equals_renormalized_unnormalized(pair):
    a, b = map(t64, pair)
    k = ev.conflict(a, b)
    assume(bool((1.0 - k > 1e-3).all()))
    direct = ev.combine(a, b, normalize=True)
    unnorm, k2 = ev.combine(a, b, normalize=False, return_conflict=True)
    torch.testing.assert_close(k2, k, rtol=0, atol=0)
    torch.testing.assert_close(ev.renormalize(unnorm, k), direct, rtol=1e-10, atol=1e-12)


def test_total_conflict_is_vacuous_and_finite():
    a = torch.tensor([1.0, 0.0]).view(2, 1, 1)
    b = torch.tensor([0.0, 1.0]).view(2, 1, 1)
    out, k = ev.combine(a, b, return_conflict=True)
    assert k.item() == 1.0
    assert torch.equal(out, torch.zeros(2, 1, 1))
    assert ev.uncertainty(out).item() == 1.0
    assert ev.pignistic(out).item() == 0.5
    assert torch.equal(ev.renormalize(ev.combine(a, b, normalize=False), k), torch.zeros(2, 1, 1))


@pytest.mark.parametrize("normalize", [True, False])
def test_gradients_are_finite_at_total_conflict(normalize):
    a = torch.tensor([1.0, 0.0]).view(2, 1, 1).requires_grad_(True)
    b = torch.tensor([0.0, 1.0]).view(2, 1, 1).requires_grad_(True)
    out = ev.combine(a, b, normalize=normalize)
    (ev.pignistic(out).sum() + out.sum()).backward()
    assert torch.isfinite(a.grad).all() and torch.isfinite(b.grad).all()
    k = ev.conflict(a, b)
    ev.renormalize(ev.combine(a, b, normalize=False), k).sum().backward()
    assert torch.isfinite(a.grad).all() and torch.isfinite(b.grad).all()


def test_combine_on_sequence_shapes_and_broadcasting():
    g = torch.Generator().manual_seed(1)
    u, v = torch.rand(2, 2, 3, 5, 6, generator=g, dtype=torch.float64)
    a = torch.stack([u, v * (1 - u)], dim=-3)  # (B=2, T=3, 2, H=5, W=6)
    b = a.flip(1)
    out, k = ev.combine(a, b, return_conflict=True)
    assert out.shape == (2, 3, 2, 5, 6) and k.shape == (2, 3, 5, 6)
    ref, k_ref = dempster_power_set(a.numpy(), b.numpy())
    np.testing.assert_allclose(out.numpy(), ref, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(k.numpy(), k_ref, atol=1e-12)
    # One measurement (2, H, W) broadcast against every frame.
    meas = a[0, 0]
    torch.testing.assert_close(ev.combine(a, meas), ev.combine(a, meas.expand_as(a)))
    assert ev.pignistic(a).shape == (2, 3, 5, 6)
    assert ev.uncertainty(a).shape == (2, 3, 5, 6)


# ------------------------------------------------------------------ numpy in / numpy out


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_numpy_in_numpy_out(dtype):
    a = np.array([0.6, 0.1], dtype=dtype).reshape(2, 1, 1)
    b = np.array([0.2, 0.5], dtype=dtype).reshape(2, 1, 1)
    out = ev.combine(a, b)
    assert isinstance(out, np.ndarray) and out.dtype == dtype
    ref, _ = dempster_power_set(a.astype(np.float64), b.astype(np.float64))
    np.testing.assert_allclose(out, ref, rtol=1e-6)
    out2, k = ev.combine(a, b, return_conflict=True)
    assert isinstance(out2, np.ndarray) and isinstance(k, np.ndarray) and k.dtype == dtype
    for fn in (ev.pignistic, ev.uncertainty):
        r = fn(a)
        assert isinstance(r, np.ndarray) and r.dtype == dtype and r.shape == (1, 1)
    assert isinstance(ev.discount(a, 0.9), np.ndarray)
    assert isinstance(ev.conflict(a, b), np.ndarray)
    assert isinstance(ev.renormalize(ev.combine(a, b, normalize=False), k), np.ndarray)
    # torch in, torch out
    assert isinstance(ev.combine(torch.from_numpy(a), torch.from_numpy(b)), torch.Tensor)


# ------------------------------------------------------------------------ hand cases


def test_pignistic_and_uncertainty_hand_cases():
    m = torch.tensor([[0.2, 1.0, 0.0, 0.0, 0.5], [0.3, 0.0, 1.0, 0.0, 0.5]]).view(2, 1, 5)
    # p(O) = 0.5 m(O) + 0.5 (1 - m(F))
    torch.testing.assert_close(
        ev.pignistic(m), torch.tensor([[0.45, 1.0, 0.0, 0.5, 0.5]]), rtol=0, atol=1e-7
    )
    torch.testing.assert_close(
        ev.uncertainty(m), torch.tensor([[0.5, 0.0, 0.0, 1.0, 0.0]]), rtol=0, atol=1e-7
    )


def test_discount_hand_case_and_bad_alpha():
    m = torch.tensor([0.5, 0.3]).view(2, 1, 1)
    d = ev.discount(m, 0.9)
    torch.testing.assert_close(d.flatten(), torch.tensor([0.45, 0.27]))
    torch.testing.assert_close(ev.uncertainty(d).flatten(), torch.tensor([0.28]))
    assert torch.equal(ev.discount(m, 0.0), torch.zeros(2, 1, 1))
    assert torch.equal(ev.discount(m, 1.0), m)
    with pytest.raises(ValueError, match=r"alpha.*1\.5"):
        ev.discount(m, 1.5)


@pytest.mark.parametrize(("channel", "measured"), [(0, "occupied"), (1, "free")])
def test_steady_state_of_aged_filter(channel, measured):
    # docs/decisions.md, "Information aging": m -> combine(discount(m, 0.9), z) with a constant
    # 0.95 measurement converges to x = 1 - 0.05 (1 - 0.9 x), i.e. x = 0.95 / 0.955.
    z = torch.zeros(2, 1, 1, dtype=torch.float64)
    z[channel] = 0.95
    m = ev.vacuous((2, 1, 1), dtype=torch.float64)
    for _ in range(200):
        m = ev.combine(ev.discount(m, 0.9), z)
    assert m[channel].item() == pytest.approx(0.95 / 0.955, abs=1e-12), measured
    assert m[1 - channel].item() == 0.0


def test_combine_hand_case():
    a = torch.tensor([0.6, 0.1]).view(2, 1, 1).double()
    b = torch.tensor([0.2, 0.5]).view(2, 1, 1).double()
    # K = 0.6*0.5 + 0.1*0.2 = 0.32; a_Θ = 0.3, b_Θ = 0.3
    # m_O = (0.12 + 0.18 + 0.06) / 0.68, m_F = (0.05 + 0.03 + 0.15) / 0.68
    out, k = ev.combine(a, b, return_conflict=True)
    assert k.item() == pytest.approx(0.32)
    assert out[0].item() == pytest.approx(0.36 / 0.68)
    assert out[1].item() == pytest.approx(0.23 / 0.68)


# --------------------------------------------------------------------------- validate


def _valid(*shape: int) -> torch.Tensor:
    return torch.full(shape, 0.25)


def test_validate_accepts_valid_masses_and_returns_them():
    m = _valid(2, 3, 2, 4, 5)
    assert ev.validate(m) is m
    arr = np.full((2, 4, 4), 0.5, dtype=np.float16)
    assert ev.validate(arr) is arr
    # float16 rounding within atol is tolerated
    tiny = torch.tensor([0.5005, 0.5]).view(2, 1, 1)
    ev.validate(tiny)


@pytest.mark.parametrize("shape", [(4, 4), (3, 4, 4), (2, 1, 4, 4)])
def test_validate_wrong_shape(shape):
    with pytest.raises(MassError, match=re.escape(f"got shape {shape}")) as err:
        ev.validate(torch.zeros(shape), name="prior")
    assert "prior must have shape (..., 2, H, W)" in str(err.value)


def test_validate_non_float():
    with pytest.raises(MassError, match=r"floating-point.*int64"):
        ev.validate(torch.zeros(2, 3, 3, dtype=torch.int64))


@pytest.mark.parametrize(
    ("value", "check", "shown"),
    [
        (float("nan"), "non-finite", "nan"),
        (float("inf"), "non-finite", "inf"),
        (-0.2, "negative mass", "-0.2"),
        (1.5, "mass above 1", "1.5"),
    ],
)
def test_validate_names_check_index_and_value(value, check, shown):
    m = _valid(2, 3, 2, 4, 5)
    m[1, 2, 1, 3, 0] = value
    with pytest.raises(MassError) as err:
        ev.validate(m, name="masses")
    msg = str(err.value)
    assert check in msg
    assert "masses[1, 2, 1, 3, 0]" in msg
    assert shown in msg


def test_validate_sum_above_one():
    m = _valid(2, 3, 2, 4, 5)
    m[0, 1, 0, 2, 4] = 0.7
    m[0, 1, 1, 2, 4] = 0.6
    with pytest.raises(MassError) as err:
        ev.validate(m)
    msg = str(err.value)
    assert "m(O) + m(F) > 1" in msg
    assert "masses[0, 1, :, 2, 4]" in msg
    assert "1.3" in msg


def test_validate_reports_the_first_failed_check_in_order():
    m = _valid(2, 2, 2)
    m[0, 0, 0] = -1.0
    m[1, 1, 1] = float("nan")
    with pytest.raises(MassError, match="non-finite"):
        ev.validate(m)


def test_vacuous_rejects_bad_shape():
    with pytest.raises(MassError, match=r"\(3, 4, 4\)"):
        ev.vacuous((3, 4, 4))
