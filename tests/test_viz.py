"""python -m dpocc.viz: one window of a dataset, in rows of frames, with a colour key."""

from __future__ import annotations

import numpy as np

from dpocc.viz import main, plot_sequence


def test_twenty_frames_in_two_rows_with_a_colour_key():
    masses = np.zeros((20, 2, 8, 8), dtype=np.float32)
    masses[:, 0, :4] = 1.0  # occupied half
    mask = np.zeros((20, 8, 8), dtype=np.uint8)
    mask[:, 2:4, 2:4] = 1
    fig = plot_sequence(masses, mask)
    shown = [ax for ax in fig.axes if ax.images]
    assert len(shown) == 20 and len({round(ax.get_position().y0, 3) for ax in shown}) == 2
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert labels == ["m(O): occupied", "m(Θ): unknown", "m(F): free", "dynamic mask"]
    ogm = plot_sequence(masses, None, ogm=True, columns=5)
    assert len({round(ax.get_position().y0, 3) for ax in ogm.axes if ax.images}) == 4
    assert ogm.legends[0].get_texts()[0].get_text() == "p(O) = 1"


def test_the_command_draws_a_window_of_a_dataset(toy_dataset, tmp_path, capsys):
    out = tmp_path / "seq.png"
    assert main([str(toy_dataset), "--split", "val", "--index", "0", "--out", str(out)]) == 0
    assert out.stat().st_size > 10_000 and f"wrote {out}" in capsys.readouterr().out
