"""Moving-object classification and dynamic points.

The rules: docs/decisions.md, "Moving objects" and "Dynamic points and mask".
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from dpocc.eogm.moving import (
    box_displacements,
    moving_boxes,
    parse_thresholds,
    points_in_boxes,
)
from dpocc.eogm.toy import pose_matrix
from dpocc.sources.frame import Boxes, ObjectType

V, P, C, S, U = (
    int(t)
    for t in (
        ObjectType.VEHICLE,
        ObjectType.PEDESTRIAN,
        ObjectType.CYCLIST,
        ObjectType.SIGN,
        ObjectType.UNKNOWN,
    )
)


def boxes(centers, types, ids, heading=None, size=(4.0, 2.0, 1.5)):
    n = len(centers)
    return Boxes(
        center=np.asarray(centers, float),
        size=np.tile(size, (n, 1)),
        heading=np.zeros(n) if heading is None else np.asarray(heading, float),
        type=np.asarray(types),
        track_id=np.asarray(ids),
    )


def test_thresholds_per_type():
    th = parse_thresholds(None)
    # Paper: 1.4 m/s and 0.8 m/s at 10 Hz.
    assert th[V] == pytest.approx(0.14) and th[P] == th[C] == th[U] == pytest.approx(0.08)
    assert math.isinf(th[S])
    assert parse_thresholds({"vehicle": 0.5})[V] == 0.5
    with pytest.raises(ValueError, match="truck"):
        parse_thresholds({"truck": 0.1})
    with pytest.raises(ValueError, match="pedestrian"):
        parse_thresholds({"pedestrian": -1})


def test_moving_by_displacement_and_type():
    pose = np.eye(4)
    t0 = boxes(
        [[5, 0, 1], [0, 5, 1], [0, -5, 1], [9, 9, 1], [3, 3, 1], [-5, 0, 1]],
        [V, V, P, P, S, C],
        ["a", "b", "c", "d", "e", "f"],
    )
    # a: 0.15 m (vehicle, moving); b: 0.13 m (vehicle, not); c: 0.09 m (ped, moving);
    # d: absent in t+1; e: sign moved 1 m (never moving); f: cyclist 0.07 m (not).
    t1 = boxes(
        [[5.15, 0, 1], [0, 5.13, 1], [0.09, -5, 1], [3, 4, 1], [-5.07, 0, 1]],
        [V, V, P, S, C],
        ["a", "b", "c", "e", "f"],
    )
    d = box_displacements(t0, pose, t1, pose)
    np.testing.assert_allclose(d[[0, 1, 2, 4, 5]], [0.15, 0.13, 0.09, 1.0, 0.07], atol=1e-12)
    assert np.isnan(d[3])
    mv = moving_boxes(t0, pose, t1, pose, parse_thresholds(None))
    assert mv.tolist() == [True, False, True, False, False, False]
    assert not moving_boxes(t0, pose, None, None, parse_thresholds(None)).any()


def test_centres_compared_in_one_frame():
    # The ego drives 1 m forward and turns by 0.1 rad between frames.
    p0 = pose_matrix(100.0, 50.0, 0.3)
    p1 = pose_matrix(100.0 + math.cos(0.3), 50.0 + math.sin(0.3), 0.4)
    world_parked = np.array([110.0, 52.0, 1.0, 1.0])
    in0 = np.linalg.inv(p0) @ world_parked
    in1 = np.linalg.inv(p1) @ world_parked
    # A car keeping pace with the ego: same vehicle-frame position in both frames.
    t0 = boxes([in0[:3], [8.0, 3.0, 1.0]], [V, V], ["parked", "pacing"])
    t1 = boxes([in1[:3], [8.0, 3.0, 1.0]], [V, V], ["parked", "pacing"])
    d = box_displacements(t0, p0, t1, p1)
    assert d[0] == pytest.approx(0.0, abs=1e-9)
    assert d[1] > 0.5
    assert moving_boxes(t0, p0, t1, p1, parse_thresholds(None)).tolist() == [False, True]


def test_duplicate_track_id_is_an_error():
    t0 = boxes([[0, 0, 1], [1, 0, 1]], [V, V], ["x", "x"])
    with pytest.raises(ValueError, match="'x' occurs twice"):
        box_displacements(t0, np.eye(4), t0, np.eye(4))


def test_points_in_enlarged_rotated_box():
    h = math.radians(30.0)
    b = boxes([[10.0, 5.0, 1.0]], [V], ["a"], heading=[h], size=(4.0, 2.0, 2.0))
    along = np.array([math.cos(h), math.sin(h), 0.0])
    across = np.array([-math.sin(h), math.cos(h), 0.0])
    c = np.array([10.0, 5.0, 1.0])
    pts = np.stack(
        [
            c + along * 2.19,  # inside the 0.2 m margin in length
            c + along * 2.21,  # outside
            c - across * 1.19,  # inside the margin in width
            c - across * 1.21,  # outside
            c + np.array([0, 0, 0.99]),  # height not enlarged: inside
            c + np.array([0, 0, 1.05]),  # outside
            c + along * 1.9 + across * 0.9,
        ]
    )
    got = points_in_boxes(pts, b, enlarge=0.4)
    assert got.tolist() == [True, False, True, False, True, False, True]
    assert not points_in_boxes(pts, b, select=np.array([False])).any()
    assert points_in_boxes(pts, b, enlarge=0.0).tolist() == [
        False,
        False,
        False,
        False,
        True,
        False,
        True,
    ]
