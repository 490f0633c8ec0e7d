"""The whole per-frame pipeline on hand-built scenes, and the static / dynamic split."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dpocc.eogm import (
    EogmConfig,
    EogmPipeline,
    GridSpec,
    process_segment,
    to_float16_masses,
)
from dpocc.eogm.toy import ToyBox, ToyScene
from dpocc.evidential import split_static_dynamic
from dpocc.sources.frame import ObjectType

VEH = int(ObjectType.VEHICLE)


def car_cells(g, center_xy, size, enlarge):
    """Cells whose area meets an axis-aligned car footprint enlarged by ``enlarge``."""
    xs, ys = np.meshgrid(g.x_centers(), g.y_centers())
    hl = 0.5 * (size[0] + enlarge) + 0.5 * g.resolution
    hw = 0.5 * (size[1] + enlarge) + 0.5 * g.resolution
    return (np.abs(xs - center_xy[0]) <= hl) & (np.abs(ys - center_xy[1]) <= hw)


def street(ego_speed=0.0):
    moving = ToyBox((6.0, 3.5), (4.0, 1.8, 1.5), 0.0, (ego_speed + 5.0, 0.0), VEH, "mover")
    parked = ToyBox((-6.0, -3.5), (4.0, 1.8, 1.5), 0.0, (0.0, 0.0), VEH, "parked")
    return ToyScene(boxes=[moving, parked], ego_speed=ego_speed, beams=32, columns=1024)


@pytest.mark.parametrize("ego_speed", [0.0, 8.0])
def test_moving_box_masked_parked_box_not(ego_speed):
    g = GridSpec(64, 64, 1 / 3)
    scene = street(ego_speed)
    pipe = EogmPipeline(g)
    f0, f1 = scene.frame(0), scene.frame(1)
    meas, mask, stats = pipe.measure(f0, f1)
    assert stats["moving"]["vehicle"] == 1 and stats["objects"]["vehicle"] == 2
    mover = car_cells(g, (6.0, 3.5), (4.0, 1.8), 0.4)
    parked = car_cells(g, (-6.0, -3.5), (4.0, 1.8), 0.4)
    assert mask.sum() >= 8
    assert not (mask & ~mover).any()  # mask cells only where the moving car's points fall
    assert (meas[0][mask] == np.float32(0.95)).all()  # ... which are occupied cells
    assert not (mask & parked).any()
    assert (meas[0][parked] > 0).sum() >= 8  # the parked car is seen, and static


def test_segment_outputs_and_last_frame():
    g = GridSpec(48, 48, 1 / 3)
    scene = street(ego_speed=3.0)
    seg = process_segment(scene.frames(6), g)
    assert seg.masses.shape == (6, 2, 48, 48) and seg.masses.dtype == np.float16
    assert seg.mask.shape == (6, 48, 48) and seg.mask.dtype == np.uint8
    assert seg.timestamps.tolist() == [0, 100_000, 200_000, 300_000, 400_000, 500_000]
    # The last frame is classified against the one before it: its mask is not empty.
    assert all(c > 0 for c in seg.stats["mask_cells"])
    assert seg.stats["moving_tracks"] == 1
    ego = EogmPipeline(g).ego
    assert (seg.masses[:, 0][:, ego] == 1.0).all() and (seg.masses[:, 1][:, ego] == 0).all()
    m = seg.masses.astype(np.float32)
    assert m.min() >= 0 and (m.sum(1) <= 1.0).all()


def test_ego_footprint_leaves_no_trail():
    # Driving on open ground: the cells the ego has just left are free, not occupied.
    g = GridSpec(48, 48, 1 / 3)
    scene = ToyScene(ego_speed=10.0, beams=32, columns=1024)
    seg = process_segment(scene.frames(5), g)
    xs, ys = np.meshgrid(g.x_centers(), g.y_centers())
    ego = EogmPipeline(g).ego
    behind = (xs > -3.0) & (xs < -1.0) & (np.abs(ys) < 0.9)
    last = seg.masses[-1].astype(np.float32)
    assert not ego[behind].any()
    assert (last[0][behind] < 0.05).all()
    assert (last[1][behind] > 0.5).all()


def test_pipeline_config_from_mapping():
    cfg = EogmConfig.from_config(
        {"moving_thresholds": {"vehicle": 0.3}, "ground": {"flatness": 0.2}, "alpha": 0.8}
    )
    assert cfg.moving_thresholds["vehicle"] == 0.3 and cfg.moving_thresholds["pedestrian"] == 0.08
    assert cfg.ground.flatness == 0.2 and cfg.alpha == 0.8
    assert EogmConfig.from_config(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match=r"eogm: unknown key\(s\) \['alpah'\]"):
        EogmConfig.from_config({"alpah": 0.9})
    with pytest.raises(ValueError, match=r"eogm.ground: unknown key\(s\) \['flat'\]"):
        EogmConfig.from_config({"ground": {"flat": 0.1}})
    with pytest.raises(ValueError, match="ego_footprint"):
        EogmConfig(ego_footprint=(1.0, 0.0, -1.0, 1.0))


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(0, 1), st.floats(0, 1)), min_size=1, max_size=40))
def test_float16_masses_stay_valid(pairs):
    o = np.array([p[0] for p in pairs])
    f = np.array([p[1] for p in pairs]) * (1 - o)
    m = np.stack([o, f])[:, None, :]
    h = to_float16_masses(m)
    assert h.dtype == np.float16
    hf = h.astype(np.float32)
    assert (hf >= 0).all() and (hf <= 1).all()
    assert (hf[0] + hf[1] <= 1.0).all()
    np.testing.assert_allclose(hf, m, atol=1e-3)


def test_split_static_dynamic():
    rng = np.random.default_rng(0)
    m = rng.uniform(0, 0.5, (3, 2, 5, 6)).astype(np.float32)
    mask = rng.random((3, 5, 6)) < 0.3
    s, d = split_static_dynamic(m, mask)
    np.testing.assert_array_equal(s + d, m)
    assert not ((s != 0) & (d != 0)).any()
    np.testing.assert_array_equal(d[:, :, ~mask[0]][0], 0)
    ts, td = split_static_dynamic(torch.from_numpy(m), torch.from_numpy(mask))
    assert isinstance(ts, torch.Tensor) and ts.dtype == torch.float32
    np.testing.assert_array_equal(ts.numpy(), s)
    np.testing.assert_array_equal(td.numpy(), d)
    with pytest.raises(ValueError, match="mask must be"):
        split_static_dynamic(m, mask[:, :4])


def test_pose_at_rest_and_rotated_lidar_give_the_same_grid():
    # The LiDAR's yaw in the vehicle frame (about 148 deg on the real TOP) must not change the
    # grid: only the column order of the range image changes.
    g = GridSpec(32, 32, 1 / 3)
    scene = street()
    a, _, _ = EogmPipeline(g).measure(scene.frame(0))
    scene.lidar_yaw = math.radians(148.0)
    b, _, _ = EogmPipeline(g).measure(scene.frame(0))
    assert (a != b).mean() < 0.03
