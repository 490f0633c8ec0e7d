"""Ring-wise region-growing ground segmentation (docs/decisions.md, "Ground segmentation")."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dpocc.eogm.grid import GridSpec
from dpocc.eogm.ground import GroundConfig, GroundSegmenter

SENSOR = np.array([1.43, 0.0])


def reference_ground(xyz, grid, sensor_xy, s=0.12, seed=0.0):
    """Cell-by-cell pure-Python version of the algorithm, written from docs/decisions.md."""
    cells: dict[tuple[int, int], list[float]] = {}
    res = grid.resolution
    for x, y, z in xyz:
        c = math.floor((x - grid.x_min) / res)
        r = math.floor((y - grid.y_min) / res)
        if 0 <= r < grid.height and 0 <= c < grid.width:
            cells.setdefault((r, c), []).append(z)
    sr = math.floor((sensor_xy[1] - grid.y_min) / res)
    sc = math.floor((sensor_xy[0] - grid.x_min) / res)

    def ring(r, c):
        return max(abs(r - sr), abs(c - sc))

    height: dict[tuple[int, int], float] = {}
    ground: set[tuple[int, int]] = set()
    all_cells = [(r, c) for r in range(grid.height) for c in range(grid.width)]
    for k in range(max(ring(r, c) for r, c in all_cells) + 1):
        for r, c in [rc for rc in all_cells if ring(*rc) == k]:
            if k == 0:
                ref = seed
            else:
                nbs = [
                    (r + dr, c + dc)
                    for dr in (-1, 0, 1)
                    for dc in (-1, 0, 1)
                    if (dr or dc)
                    and 0 <= r + dr < grid.height
                    and 0 <= c + dc < grid.width
                    and ring(r + dr, c + dc) == k - 1
                ]
                ref = sum(height[n] for n in nbs) / len(nbs)
            zs = cells.get((r, c))
            if zs and max(zs) - min(zs) < s and abs(max(zs) - ref) < s:
                ground.add((r, c))
                height[(r, c)] = max(zs)
            else:
                height[(r, c)] = ref
    labels = []
    for x, y, _ in xyz:
        c = math.floor((x - grid.x_min) / res)
        r = math.floor((y - grid.y_min) / res)
        labels.append((r, c) in ground)
    return np.array(labels)


def plane_points(grid, per_cell=3, z=lambda x, y: 0.0 * x, rng=None):
    rng = rng or np.random.default_rng(0)
    n = grid.height * grid.width * per_cell
    x = rng.uniform(grid.x_min, grid.x_max, n)
    y = rng.uniform(grid.y_min, grid.y_max, n)
    return np.stack([x, y, z(x, y)], axis=1)


def test_flat_ground_and_an_obstacle():
    g = GridSpec(36, 36, 1 / 3)
    pts = plane_points(g)
    box = np.stack(
        np.meshgrid(np.linspace(3.0, 4.0, 5), np.linspace(-1, 1, 7), np.linspace(0.0, 1.5, 6)), -1
    ).reshape(-1, 3)
    xyz = np.concatenate([pts, box])
    res = GroundSegmenter(g, SENSOR).segment(xyz)
    on_box_cells = (xyz[:, 0] >= 3.0) & (xyz[:, 0] <= 4.34) & (np.abs(xyz[:, 1]) <= 1.34)
    assert res.is_ground[len(pts) :].sum() == 0  # every box point (tall cells) is an obstacle
    assert res.is_ground[: len(pts)][~on_box_cells[: len(pts)]].all()
    # The growth passes behind the obstacle: the flat ground beyond it is ground too.
    behind = (pts[:, 0] > 4.5) & (np.abs(pts[:, 1]) < 0.5)
    assert behind.any() and res.is_ground[: len(pts)][behind].all()


def test_slope_is_followed_but_a_step_is_not():
    g = GridSpec(24, 24, 1 / 3)
    # A 10 % ramp rising along x (3.3 cm per cell, within s = 0.12 m per ring) ...
    ramp = plane_points(g, z=lambda x, y: np.maximum(x - 2.0, 0.0) * 0.1)
    res = GroundSegmenter(g, SENSOR).segment(ramp)
    assert res.is_ground.mean() > 0.99
    # ... but a 0.3 m platform (a kerb-like step) is not ground, even though it is flat.
    step = plane_points(g, z=lambda x, y: np.where(y > 2.0, 0.3, 0.0))
    res = GroundSegmenter(g, SENSOR).segment(step)
    assert not res.is_ground[step[:, 1] > 2.4].any()
    assert res.is_ground[step[:, 1] < 1.9].all()


def test_seed_uses_the_real_sensor_height():
    # Vehicle-frame ground is z = 0. Seeding as the released code does (-0.2 m, a sensor-frame
    # value, with the sensor 2.184 m up) finds no ground at all.
    g = GridSpec(16, 16, 1 / 3)
    pts = plane_points(g)
    assert GroundSegmenter(g, SENSOR).segment(pts).is_ground.all()
    bad = GroundSegmenter(g, SENSOR, GroundConfig(seed_z=-0.2 - 2.184)).segment(pts)
    assert not bad.is_ground.any()


def test_unevenly_spread_points_are_not_flat():
    g = GridSpec(16, 16, 1 / 3)
    xyz = np.array([[2.1, 0.1, 0.0], [2.2, 0.2, 0.13]])  # one cell, spread 0.13 >= s
    assert not GroundSegmenter(g, SENSOR).segment(xyz).is_ground.any()
    xyz[1, 2] = 0.11
    assert GroundSegmenter(g, SENSOR).segment(xyz).is_ground.all()


def test_matches_the_cell_by_cell_reference():
    rng = np.random.default_rng(3)
    g = GridSpec(20, 18, 1 / 3)
    base = plane_points(g, per_cell=2, z=lambda x, y: 0.02 * x + 0.01 * y, rng=rng)
    base[:, 2] += rng.normal(0.0, 0.02, len(base))
    clutter = np.stack(
        [
            rng.uniform(g.x_min, g.x_max, 150),
            rng.uniform(g.y_min, g.y_max, 150),
            rng.uniform(0.0, 2.0, 150),
        ],
        axis=1,
    )
    xyz = np.concatenate([base, clutter])
    got = GroundSegmenter(g, SENSOR).segment(xyz).is_ground
    want = reference_ground(xyz, g, SENSOR)
    assert 0.2 < want.mean() < 0.95  # a mixed scene
    np.testing.assert_array_equal(got, want)


def test_other_cell_size_and_errors():
    g = GridSpec(24, 24, 1 / 3)
    pts = plane_points(g)
    seg = GroundSegmenter(g, SENSOR, GroundConfig(cell=0.5))
    assert seg.grid.shape == (16, 16)
    assert seg.segment(pts).is_ground.all()
    with pytest.raises(ValueError, match="outside the ground grid"):
        GroundSegmenter(GridSpec(4, 4, 1 / 3), np.array([5.0, 0.0]))
    with pytest.raises(ValueError, match=r"eogm\.ground\.flatness"):
        GroundConfig(flatness=0)


def test_kerb_higher_than_s_needs_max_step():
    # A road at z = 0 and a sidewalk raised by a 0.15 m kerb for y > 2 m, with a car roof.
    g = GridSpec(30, 30, 1 / 3)
    pts = plane_points(g, z=lambda x, y: np.where(y > 2.0, 0.15, 0.0))
    roof = np.stack(
        np.meshgrid(np.linspace(-3.0, -1.0, 9), np.linspace(-3.0, -2.0, 5), [1.5]), -1
    ).reshape(-1, 3)
    xyz = np.concatenate([pts, roof])
    walk = xyz[:, 1] > 2.4
    spec = GroundSegmenter(g, SENSOR).segment(xyz).is_ground
    assert not spec[walk].any()  # the released code's single s = 0.12 m: the kerb stops the growth
    climb = GroundSegmenter(g, SENSOR, GroundConfig(max_step=0.2)).segment(xyz).is_ground
    assert climb[walk].mean() > 0.95
    assert not climb[len(pts) :].any()  # the flat roof 1.5 m up is still an obstacle
    assert GroundConfig(max_step=0.2).step == 0.2 and GroundConfig().step == 0.12
