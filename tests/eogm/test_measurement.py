"""Measurement grids from rays (docs/decisions.md, "Free space")."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dpocc.eogm import EogmPipeline, GridSpec
from dpocc.eogm.measurement import MeasurementConfig, RayCaster, measurement_masses
from dpocc.eogm.toy import ToyBox, ToyScene

SENSOR = np.array([1.43, 0.0])


def dda_cells(grid, origin, theta):
    """Cells crossed by a ray, with entry distances: a pure-Python grid walk (Amanatides-Woo)."""
    res = grid.resolution
    dx, dy = math.cos(theta), math.sin(theta)
    c = math.floor((origin[0] - grid.x_min) / res)
    r = math.floor((origin[1] - grid.y_min) / res)
    step_c = 1 if dx > 0 else -1
    step_r = 1 if dy > 0 else -1
    next_x = grid.x_min + (c + (step_c > 0)) * res
    next_y = grid.y_min + (r + (step_r > 0)) * res
    t_x = (next_x - origin[0]) / dx if abs(dx) > 1e-15 else math.inf
    t_y = (next_y - origin[1]) / dy if abs(dy) > 1e-15 else math.inf
    dt_x = res / abs(dx) if abs(dx) > 1e-15 else math.inf
    dt_y = res / abs(dy) if abs(dy) > 1e-15 else math.inf
    t = 0.0
    out = []
    while 0 <= r < grid.height and 0 <= c < grid.width:
        t_next = min(t_x, t_y)
        if t_next > t + 1e-12:  # skip cells only touched (the ray starting on a grid line)
            out.append((r, c, t))
        if t_x < t_y:
            t, c, t_x = t_x, c + step_c, t_x + dt_x
        else:
            t, r, t_y = t_y, r + step_r, t_y + dt_y
    return out


def reference_free(grid, caster, occupied, az, reach):
    """Free cells by walking each bin's centre ray cell by cell."""
    free = np.zeros(grid.shape, bool)
    bins = caster.bin_of(az)
    for b, theta in enumerate(caster.bin_centers()):
        sel = bins == b
        if not sel.any():
            continue
        far = reach[sel].max()
        for r, c, t in dda_cells(grid, SENSOR, theta):
            if occupied[r, c] or t >= far:
                break
            free[r, c] = True
    return free


def test_ray_caster_matches_a_grid_walk():
    rng = np.random.default_rng(0)
    g = GridSpec(30, 26, 1 / 3)
    caster = RayCaster(g, SENSOR, 96)
    for trial in range(3):
        occupied = rng.random(g.shape) < 0.04
        n = 400
        az = rng.uniform(-math.pi, math.pi, n)
        reach = rng.uniform(0.5, 8.0, n)
        reach[rng.random(n) < 0.1] = np.inf  # beams without a return
        got = caster.free_cells(occupied, az, reach)
        want = reference_free(g, caster, occupied, az, reach)
        want &= ~occupied
        np.testing.assert_array_equal(got, want, err_msg=f"trial {trial}")
        assert want.sum() > 50


def test_entries_are_an_exact_traversal():
    g = GridSpec(16, 20, 1 / 3)
    caster = RayCaster(g, SENSOR, 40)
    for b, theta in enumerate(caster.bin_centers()):
        sel = caster.entry_bin == b
        cells = caster.entry_cell[sel]
        walk = dda_cells(g, SENSOR, theta)
        assert cells.tolist() == [r * g.width + c for r, c, _ in walk]
        np.testing.assert_allclose(caster.entry_r_in[sel], [t for *_, t in walk], atol=1e-9)


def wall_scene(**kw):
    # A 0.5 m thick, 6 m wide, 2.5 m high wall whose face is 8.1 m ahead of the vehicle origin.
    return ToyScene(boxes=[ToyBox((8.35, 0.0), (0.5, 6.0, 2.5))], beams=32, columns=1024, **kw)


def test_wall_free_before_occupied_at_unknown_behind():
    g = GridSpec(64, 64, 1 / 3)
    pipe = EogmPipeline(g)
    meas, mask, stats = pipe.measure(wall_scene().frame(0))
    xs, ys = np.meshgrid(g.x_centers(), g.y_centers())
    m_o, m_f = meas
    unknown = (m_o == 0) & (m_f == 0)
    occ_band = (xs > 8.0) & (xs < 8.34) & (np.abs(ys) < 2.8)
    assert (m_o[occ_band] == pytest.approx(0.95)) and occ_band.sum() == 16
    front = (xs > 4.6) & (xs < 7.9) & (np.abs(ys) < 2.0)
    assert np.all(m_f[front] == np.float32(0.95))
    # Behind the wall, inside its shadow (seen from the sensor at x = 1.43 m): unknown.
    shadow = (xs > 8.7) & (np.abs(ys) < 2.5 * (xs - 1.43) / (8.1 - 1.43))
    assert shadow.sum() > 40 and unknown[shadow].all()
    # Beside the wall the ground is seen all the way to the border.
    assert np.all(m_f[(xs > 9.0) & (np.abs(ys) > 5.0)] == np.float32(0.95))
    # Occupied exactly where the wall is: nothing else in the grid is occupied.
    assert ((m_o > 0) & ~occ_band & ~((xs > 8.0) & (xs < 8.7) & (np.abs(ys) < 3.1))).sum() == 0
    assert not mask.any() and stats["mask_cells"] == 0


def test_beams_without_return_reach_the_border():
    g = GridSpec(32, 32, 1 / 3)
    scene = ToyScene(ground=False, beams=8, columns=256)  # nothing to hit at all
    pipe = EogmPipeline(g)
    meas, _, _ = pipe.measure(scene.frame(0))
    free = meas[1] > 0
    assert (free | pipe.ego).all() and not (free & pipe.ego).any()
    # With a 3 m miss range only cells near the sensor are free.
    from dpocc.eogm.pipeline import EogmConfig

    short = EogmPipeline(g, EogmConfig(measurement=MeasurementConfig(miss_range=3.0)))
    meas, _, _ = short.measure(scene.frame(0))
    xs, ys = np.meshgrid(g.x_centers(), g.y_centers())
    far = np.hypot(xs - 1.43, ys) > 3.0 + 0.5
    assert not (meas[1][far] > 0).any() and (meas[1] > 0).sum() > 50


def test_measurement_masses_and_config_errors():
    occ = np.zeros((4, 4), bool)
    free = np.zeros((4, 4), bool)
    ego = np.zeros((4, 4), bool)
    occ[0, 0] = free[0, 0] = True  # occupied wins
    free[1, 1] = True
    ego[2, 2] = True
    m = measurement_masses(occ, free, MeasurementConfig(), ego)
    assert m[:, 0, 0].tolist() == pytest.approx([0.95, 0.0])
    assert m[:, 1, 1].tolist() == pytest.approx([0.0, 0.95])
    assert m[:, 2, 2].tolist() == [1.0, 0.0] and m[:, 3, 3].tolist() == [0.0, 0.0]
    with pytest.raises(ValueError, match="free_mass"):
        MeasurementConfig(free_mass=1.5)
    with pytest.raises(ValueError, match="azimuth_bins"):
        MeasurementConfig(azimuth_bins=2)
    with pytest.raises(ValueError, match="outside the grid"):
        RayCaster(GridSpec(4, 4, 1 / 3), np.array([3.0, 0.0]), 16)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("n_bins", [2650, 20000])
def test_bin_of_direction_is_bin_of_numpy_azimuth(dtype, n_bins):
    """Directions next to bin edges too: torch's atan2 gives the bins, numpy's decides there."""
    grid = GridSpec(height=64, width=64, resolution=1 / 3)
    caster = RayCaster(grid, SENSOR, n_bins)
    rng = np.random.default_rng(5)
    n = 100_000
    edge = -math.pi + rng.integers(0, n_bins + 1, n) * caster.bin_width
    az = edge + rng.normal(size=n) * rng.choice([1e-9, 1e-7, 1e-5, 1e-3], n)
    r = rng.uniform(0.1, 80.0, n)
    dir_x, dir_y = (r * np.cos(az)).astype(dtype), (r * np.sin(az)).astype(dtype)
    want = caster.bin_of(np.arctan2(dir_y, dir_x))
    assert np.array_equal(caster.bin_of_direction(dir_x, dir_y), want)
