"""Statistics of simulated segments, tested loosely against the Waymo TOP figures."""

import pytest

from dpocc.sources.sim import SimSource
from dpocc.sources.sim.stats import segment_stats


def test_reduced_segment_statistics():
    src = SimSource(num_segments=1, seed=0, frames_per_segment=40, lidar={"columns": 300})
    st = segment_stats(src.segment("sim-0-0000"))
    pixels = 64 * 300
    # Waymo TOP: about 150k returns of 64 x 2650 = 169,600 pixels (about 88 %)
    assert 0.75 < st["points_mean"] / pixels < 0.97
    assert 10 <= st["boxes_mean"] <= 150
    assert st["frac_frames_moving"] >= 0.5
    assert sum(st["moving_tracks"].values()) >= 2


@pytest.mark.slow
def test_default_segment_statistics():
    src = SimSource(num_segments=2, seed=0)
    for name in src.segment_names():
        st = segment_stats(src.segment(name))
        assert 120_000 < st["points_mean"] < 175_000
        assert st["boxes_mean"] >= 15
        assert st["frac_frames_moving"] >= 0.5
        assert st["moving_tracks"]["VEHICLE"] + st["moving_tracks"]["PEDESTRIAN"] >= 3
