"""Temporal fusion: warp, discount, Dempster combination (docs/decisions.md, "Temporal fusion")."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dpocc.eogm.fusion import TemporalFilter, warp_masses
from dpocc.eogm.grid import GridSpec
from dpocc.eogm.toy import pose_matrix


def random_masses(rng, shape):
    o = rng.uniform(0, 1, shape)
    f = rng.uniform(0, 1, shape) * (1 - o)
    return np.stack([o, f]).astype(np.float64)


@pytest.mark.parametrize("interpolation", ["bilinear", "nearest"])
def test_whole_cell_translation_is_an_exact_shift(interpolation):
    g = GridSpec(20, 24, 1 / 3)
    rng = np.random.default_rng(0)
    prev = random_masses(rng, g.shape)
    p0 = pose_matrix(50.0, -20.0, 0.7)
    # The ego moves 1 m forward (3 cells along x) and 2/3 m left (2 cells along y).
    fwd = np.array([math.cos(0.7), math.sin(0.7)])
    left = np.array([-math.sin(0.7), math.cos(0.7)])
    xy = np.array([50.0, -20.0]) + 1.0 * fwd + (2.0 / 3.0) * left
    p1 = pose_matrix(xy[0], xy[1], 0.7)
    out = warp_masses(prev, p0, p1, g, interpolation)
    # A static cell at column c in frame 0 is at column c - 3, row r - 2 in frame 1.
    np.testing.assert_array_equal(out[:, :-2, :-3], prev[:, 2:, 3:])
    assert not out[:, -2:, :].any() and not out[:, :, -3:].any()  # entering cells: vacuous


def test_quarter_turn_is_a_rotation_of_the_array():
    g = GridSpec(16, 16, 1 / 3)
    prev = random_masses(np.random.default_rng(1), g.shape)
    out = warp_masses(prev, np.eye(4), pose_matrix(0.0, 0.0, math.pi / 2), g)
    # Turning left by 90 degrees: what was ahead (+x) is now on the right (-y).
    np.testing.assert_allclose(out, np.rot90(prev, k=1, axes=(1, 2)), atol=1e-12)


def forward_splat(prev, p0, p1, g):
    """The released code's scheme: push each old cell to its nearest new cell (leaves holes)."""
    out = np.zeros_like(prev)
    hit = np.zeros(g.shape, bool)
    rel = np.linalg.inv(p1) @ p0
    xs, ys = np.meshgrid(g.x_centers(), g.y_centers())
    px = rel[0, 0] * xs + rel[0, 1] * ys + rel[0, 3]
    py = rel[1, 0] * xs + rel[1, 1] * ys + rel[1, 3]
    c = np.round((px - g.x_centers()[0]) / g.resolution).astype(int)
    r = np.round((py - g.y_centers()[0]) / g.resolution).astype(int)
    ok = (c >= 0) & (c < g.width) & (r >= 0) & (r < g.height)
    out[:, r[ok], c[ok]] = prev[:, ok]
    hit[r[ok], c[ok]] = True
    return out, hit


@pytest.mark.parametrize("interpolation", ["bilinear", "nearest"])
def test_no_holes_under_rotation(interpolation):
    g = GridSpec(40, 40, 1 / 3)
    prev = np.stack([np.full(g.shape, 0.6), np.full(g.shape, 0.3)])
    p0 = np.eye(4)
    p1 = pose_matrix(0.4, 0.1, math.radians(30.0))
    out = warp_masses(prev, p0, p1, g, interpolation)
    # Every cell whose centre came from well inside the old grid holds the old (constant) mass.
    rel = np.linalg.inv(p0) @ p1
    xs, ys = np.meshgrid(g.x_centers(), g.y_centers())
    sx = rel[0, 0] * xs + rel[0, 1] * ys + rel[0, 3]
    sy = rel[1, 0] * xs + rel[1, 1] * ys + rel[1, 3]
    margin = g.resolution
    inside = (np.abs(sx) < g.x_max - margin) & (np.abs(sy) < g.y_max - margin)
    assert inside.sum() > 0.6 * inside.size
    np.testing.assert_allclose(out[0][inside], 0.6, atol=1e-12)
    np.testing.assert_allclose(out[1][inside], 0.3, atol=1e-12)
    outside = (np.abs(sx) > g.x_max + margin) | (np.abs(sy) > g.y_max + margin)
    assert outside.any() and not out[:, outside].any()
    # The forward splat of the released code leaves holes inside the same region.
    _, hit = forward_splat(prev, p0, p1, g)
    assert (~hit & inside).sum() > 10


def test_constant_measurement_converges_to_the_steady_state():
    g = GridSpec(4, 4, 1 / 3)
    meas = np.zeros((2, 4, 4))
    meas[0, :2] = 0.95  # occupied rows
    meas[1, 2:] = 0.95  # free rows
    filt = TemporalFilter(g, alpha=0.9)
    first = filt.update(meas, np.eye(4))
    np.testing.assert_allclose(first, meas)  # the vacuous prior leaves the measurement as is
    for _ in range(60):
        post = filt.update(meas, np.eye(4))
    # docs/decisions.md, "Information aging": m = 0.95 + 0.045 m at the fixed point,
    # m = 0.95 / 0.955.
    np.testing.assert_allclose(post[0, :2], 0.95 / 0.955, atol=1e-9)
    np.testing.assert_allclose(post[1, 2:], 0.95 / 0.955, atol=1e-9)
    assert not post[1, :2].any() and not post[0, 2:].any()


def test_one_step_by_hand():
    g = GridSpec(2, 2, 1 / 3)
    filt = TemporalFilter(g, alpha=0.9)
    a = np.zeros((2, 2, 2))
    a[0, 0, 0] = 0.8
    a[1, 0, 0] = 0.1
    filt.update(a, np.eye(4))
    b = np.zeros((2, 2, 2))
    b[1, 0, 0] = 0.95
    post = filt.update(b, np.eye(4))
    # prior (0.72, 0.09, Θ 0.19); meas (0, 0.95, Θ 0.05): K = 0.72 * 0.95
    k = 0.72 * 0.95
    assert post[0, 0, 0] == pytest.approx(0.72 * 0.05 / (1 - k))
    assert post[1, 0, 0] == pytest.approx((0.09 * 0.95 + 0.09 * 0.05 + 0.19 * 0.95) / (1 - k))


def test_errors():
    g = GridSpec(4, 4, 1 / 3)
    with pytest.raises(ValueError, match="alpha"):
        TemporalFilter(g, alpha=1.5)
    with pytest.raises(ValueError, match="interpolation"):
        warp_masses(np.zeros((2, 4, 4)), np.eye(4), np.eye(4), g, "cubic")
    with pytest.raises(ValueError, match=r"\(2, 4, 4\)"):
        TemporalFilter(g).update(np.zeros((2, 3, 4)), np.eye(4))
