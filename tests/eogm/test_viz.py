"""eOGM / OGM colours and the sequence picture command."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dpocc.eogm import EogmConfig, GridSpec
from dpocc.eogm.toy import ToySource
from dpocc.evidential import pignistic
from dpocc.generate import generate_dataset
from dpocc.viz import eogm_to_rgb, main, ogm_to_rgb, plot_sequence


def test_paper_colours():
    m = np.zeros((2, 1, 4), np.float32)
    m[0, 0, 0] = 1.0  # occupied -> red
    m[1, 0, 1] = 1.0  # free -> blue
    # cell 2: vacuous -> green (occluded); cell 3: a mix
    m[:, 0, 3] = [0.5, 0.25]
    rgb = eogm_to_rgb(m)
    assert rgb.shape == (1, 4, 3)
    np.testing.assert_allclose(rgb[0, :3], [[1, 0, 0], [0, 0, 1], [0, 1, 0]])
    np.testing.assert_allclose(rgb[0, 3], [0.5, 0.25, 0.25])
    # p(O) colours agree with the mass colours for pure cells.
    np.testing.assert_allclose(ogm_to_rgb(pignistic(m))[0, :3], rgb[0, :3])
    np.testing.assert_allclose(ogm_to_rgb(np.array([0.75]))[0], [0.5, 0.5, 0.0])
    assert eogm_to_rgb(torch.from_numpy(m)).shape == (1, 4, 3)
    with pytest.raises(ValueError, match=r"\(\.\.\., 2, H, W\)"):
        eogm_to_rgb(np.zeros((3, 2, 2)))


def test_plot_sequence_checks_shapes():
    m = np.zeros((3, 2, 8, 8), np.float32)
    fig = plot_sequence(m, np.zeros((3, 8, 8)), frames=[0, 2])
    assert len(fig.axes) == 2
    with pytest.raises(ValueError, match="outside the sequence"):
        plot_sequence(m, frames=[3])
    with pytest.raises(ValueError, match="mask must be"):
        plot_sequence(m, np.zeros((2, 8, 8)))


def test_viz_command_writes_a_picture(tmp_path, capsys):
    src = ToySource(num_segments=1, frames_per_segment=8, beams=16, columns=256)
    generate_dataset(
        src,
        tmp_path / "ds",
        grid=GridSpec(32, 32, 1 / 3),
        eogm=EogmConfig(),
        dataset={
            "sequence_length": 6,
            "split": {"seed": 0, "fractions": {"train": 0.0, "val": 1.0, "test": 0.0}},
        },
    )
    out = tmp_path / "pic" / "seq.png"
    assert (
        main(
            [
                str(tmp_path / "ds"),
                "--split",
                "val",
                "--index",
                "1",
                "--out",
                str(out),
                "--every",
                "2",
            ]
        )
        == 0
    )
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 2000
    assert main([str(tmp_path / "missing"), "--out", str(out)]) == 2
    assert "no such dataset directory" in capsys.readouterr().err
