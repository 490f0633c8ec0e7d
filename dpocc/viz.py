"""Pictures of eOGMs and OGMs in the paper's colours (occupied red, occluded green, free blue).

- :func:`eogm_to_rgb`: RGB = (m(O), m(Θ), m(F)) per cell.
- :func:`ogm_to_rgb`: an occupancy probability p(O) as the same colours: p = 1 red, p = 0.5
  green (no information), p = 0 blue, blended linearly in between.
- :func:`plot_sequence`: a strip of frames with the dynamic mask outlined.
- :func:`figure3`: the paper's Figure 3, a strip of one window (inputs, ground truth and each
  prediction at chosen horizons) with a key to the colours; drawn by :mod:`dpocc.report` and,
  for a validation window during training, by :mod:`dpocc.forecaster`.

Grids are drawn with the row index (y, left) upwards and the column index (x, forward) to the
right, so the ego vehicle drives to the right as in the paper's figures.

Command line::

    python -m dpocc.viz DATASET --split val --index 0 --out seq.png [--every 2] [--ogm]
"""

from __future__ import annotations

import argparse
import sys
import textwrap
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from dpocc.atomic import save_figure
from dpocc.predictors import baseline_styles, network_names

__all__ = [
    "BASELINE_STYLE",
    "COLOUR_KEY",
    "DISPLAY_NAMES",
    "FIGURE3_TIMES",
    "eogm_to_rgb",
    "figure3",
    "main",
    "ogm_to_rgb",
    "plot_sequence",
    "text_inches",
]

# The networks' names in tables and figures (by class name) and the baselines' curve styles:
# dpocc.predictors, the one registry of predictors.
DISPLAY_NAMES = network_names()
BASELINE_STYLE = baseline_styles()
FIGURE3_TIMES = (0.1, 0.5, 1.0, 1.5)  # seconds after the last input (paper, Figure 3)
ROW_LABEL_WIDTH = 18  # characters per line of a Figure 3 row label (written across)
# What the colours of Figure 3 mean (dpocc.viz.eogm_to_rgb): RGB = (m(O), m(Θ), m(F)).
COLOUR_KEY = (
    ((1.0, 0.0, 0.0), "occupied, m(O)"),
    ((0.0, 1.0, 0.0), "unknown (occluded or unseen), m(Θ)"),
    ((0.0, 0.0, 1.0), "free, m(F)"),
)


def _numpy(x: Any) -> np.ndarray:
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=np.float32)


def eogm_to_rgb(masses: Any) -> np.ndarray:
    """Colour eOGMs: red = m(O), green = m(Θ) = 1 - m(O) - m(F), blue = m(F).

    Args:
        masses: ``(..., 2, H, W)`` masses (numpy or torch).

    Returns:
        ``(..., H, W, 3)`` float32 RGB in [0, 1].
    """
    m = _numpy(masses)
    if m.ndim < 3 or m.shape[-3] != 2:
        raise ValueError(f"masses must be (..., 2, H, W), got shape {m.shape}")
    o, f = m[..., 0, :, :], m[..., 1, :, :]
    rgb = np.stack([o, 1.0 - o - f, f], axis=-1)
    return np.clip(rgb, 0.0, 1.0)


def ogm_to_rgb(p_occupied: Any) -> np.ndarray:
    """Colour occupancy probabilities: red for 1, green for 0.5, blue for 0.

    ``(red, green, blue) = (max(2p - 1, 0), 1 - |2p - 1|, max(1 - 2p, 0))``: the pignistic
    p(O) of a grid whose masses were all on O, on Θ or on F gives exactly the colours of
    :func:`eogm_to_rgb`.

    Args:
        p_occupied: ``(..., H, W)`` p(O) in [0, 1].

    Returns:
        ``(..., H, W, 3)`` float32 RGB.
    """
    p = np.clip(_numpy(p_occupied), 0.0, 1.0)
    d = 2.0 * p - 1.0
    return np.stack([np.maximum(d, 0.0), 1.0 - np.abs(d), np.maximum(-d, 0.0)], axis=-1)


def plot_sequence(
    masses: Any,
    mask: Any | None = None,
    *,
    frames: Sequence[int] | None = None,
    ogm: bool = False,
    dt: float = 0.1,
    title: str | None = None,
    cell_inches: float = 1.6,
    columns: int = 10,
) -> Any:
    """Rows of at most ``columns`` eOGM (or OGM) frames with the dynamic mask outlined in
    white, and a colour key below them.

    Args:
        masses: ``(T, 2, H, W)`` masses.
        mask: optional ``(T, H, W)`` dynamic masks.
        frames: indices of the frames to draw (default: all).
        ogm: draw p(O) (:func:`ogm_to_rgb`) instead of the masses.
        dt: seconds between frames, for the captions.
        title: figure title.
        cell_inches: width of one frame in inches.
        columns: frames per row (20 frames in one row made a 3840-pixel-wide strip).

    Returns:
        A matplotlib Figure.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from dpocc.evidential import pignistic

    m = _numpy(masses)
    if m.ndim != 4 or m.shape[1] != 2:
        raise ValueError(f"masses must be (T, 2, H, W), got shape {m.shape}")
    t_len = m.shape[0]
    idx = list(range(t_len)) if frames is None else [int(i) for i in frames]
    for i in idx:
        if not 0 <= i < t_len:
            raise ValueError(f"frame index {i} is outside the sequence of {t_len} frames")
    md = None if mask is None else _numpy(mask)
    if md is not None and md.shape != (t_len, *m.shape[2:]):
        raise ValueError(f"mask must be {(t_len, *m.shape[2:])}, got shape {md.shape}")
    rgb = ogm_to_rgb(pignistic(m)) if ogm else eogm_to_rgb(m)
    from matplotlib.patches import Patch

    n = len(idx)
    cols = max(1, min(columns, n))
    nrows = -(-n // cols)
    fig, axes = plt.subplots(
        nrows, cols, figsize=(cell_inches * cols, cell_inches * 1.2 * nrows + 0.6), squeeze=False
    )
    for ax in axes.flat[n:]:
        ax.axis("off")
    for ax, i in zip(axes.flat, idx, strict=False):
        ax.imshow(rgb[i], origin="lower", interpolation="nearest")
        if md is not None and md[i].any():
            ax.contour(md[i], levels=[0.5], colors="white", linewidths=0.8, origin="lower")
        ax.set_title(f"t={i * dt:.1f}s", fontsize=8)
        ax.set_xticks([])
        ax.set_yticks([])
    if title:
        fig.suptitle(title, fontsize=9)
    if ogm:
        key = [("p(O) = 1", (1, 0, 0)), ("p(O) = 0.5", (0, 1, 0)), ("p(O) = 0", (0, 0, 1))]
    else:
        key = [
            ("m(O): occupied", (1, 0, 0)),
            ("m(Θ): unknown", (0, 1, 0)),
            ("m(F): free", (0, 0, 1)),
        ]
    handles = [Patch(facecolor=c, edgecolor="0.3", label=t) for t, c in key]
    if md is not None:
        handles.append(Patch(facecolor="0.6", edgecolor="white", lw=1.5, label="dynamic mask"))
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.35 / (cell_inches * 1.2 * nrows + 0.6), 1, 1))
    return fig


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m dpocc.viz``: draw one window of a dataset."""
    from dpocc.shards import ShardDataset, ShardError

    ap = argparse.ArgumentParser(
        prog="python -m dpocc.viz",
        description="Draw one eOGM window of a dataset written by dpocc.generate.",
    )
    ap.add_argument("dataset", type=Path, help="dataset directory (holds manifest.json)")
    ap.add_argument("--split", default="val", choices=["train", "val", "test"])
    ap.add_argument("--index", type=int, default=0, help="window index within the split")
    ap.add_argument("--out", type=Path, default=Path("seq.png"), help="output image (.png)")
    ap.add_argument("--every", type=int, default=1, help="draw every N-th frame")
    ap.add_argument("--ogm", action="store_true", help="draw p(O) instead of the masses")
    ap.add_argument("--dpi", type=int, default=120)
    args = ap.parse_args(argv)
    if args.every < 1:
        ap.error(f"--every must be >= 1, got {args.every}")
    try:
        ds = ShardDataset(args.dataset, split=args.split)
        if not 0 <= args.index < len(ds):
            ap.error(f"--index {args.index} is outside the {args.split} split ({len(ds)} windows)")
        item = ds[args.index]
    except ShardError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    t_len = item["masses"].shape[0]
    fig = plot_sequence(
        item["masses"],
        item["mask"],
        frames=range(0, t_len, args.every),
        ogm=args.ogm,
        title=f"{item['segment']} frames {item['start']}-{item['start'] + t_len - 1} "
        f"({args.split} #{args.index})",
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    from dpocc.atomic import save_figure, storage_errors

    with storage_errors(args.out):
        save_figure(fig, args.out, dpi=args.dpi)
    print(f"wrote {args.out}")
    return 0


def text_inches(chars: int, fontsize: float) -> float:
    """About the width of ``chars`` characters of DejaVu Sans at ``fontsize`` points."""
    return chars * 0.62 * fontsize / 72


def figure3(
    inputs: Any,
    truth: Any,
    predictions: dict[str, Any],
    path: Path | None = None,
    step_seconds: float = 0.1,
    times: Sequence[float] = FIGURE3_TIMES,
    one_step: bool = False,
) -> Any:
    """Qualitative strip of one window, with a key to the colours under it.

    Args:
        inputs: input masses ``(T_in, 2, H, W)``.
        truth: true masses of the predicted frames ``(T_out, 2, H, W)``.
        predictions: label -> predicted masses ``(T_out, 2, H, W)``; the labels are the row
            names, wrapped to lines of :data:`ROW_LABEL_WIDTH` characters (the figure grows to
            fit them).
        times: prediction times to show, seconds after the last input.
        one_step: the predictions are one-step (teacher forcing, stage 1): each frame from the
            true frames before it, so columns are frame times, not horizons.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    from dpocc.labels import wrap_label

    steps = [round(t / step_seconds) - 1 for t in times]
    steps = [s for s in steps if 0 <= s < len(truth)]
    cols = max(len(inputs), len(steps))
    if one_step:  # frame times from the first frame
        input_titles = [f"t={i * step_seconds:.1f} s" for i in range(len(inputs))]
    else:  # frames before the last input
        input_titles = [f"t={i - len(inputs) + 1}" for i in range(len(inputs))]
    rows = [("inputs", [eogm_to_rgb(m) for m in inputs], input_titles)]
    if one_step:  # frame times; each prediction made from the true frames before its frame
        labels = [f"t={(s + len(inputs)) * step_seconds:.1f} s" for s in steps]
        pred_labels = [f"{label}\n1 step ahead" for label in labels]
    else:  # horizons after the last input
        labels = pred_labels = [f"+{(s + 1) * step_seconds:.1f} s" for s in steps]
    rows.append(("ground truth", [eogm_to_rgb(truth[s]) for s in steps], labels))
    for name, pred in predictions.items():
        rows.append((name, [eogm_to_rgb(pred[s]) for s in steps], pred_labels))
    names = [wrap_label(name, ROW_LABEL_WIDTH) for name, _, _ in rows]
    longest = max(len(line) for name in names for line in name.splitlines())
    # the row names are written across, left of the rows: the figure grows by the longest line
    size = (1.9 * cols + text_inches(longest, 9) + 0.4, 1.9 * len(rows) + 1.1 + 0.4 * one_step)
    fig, axes = plt.subplots(len(rows), cols, figsize=size, squeeze=False, layout="constrained")
    for i, (_, images, titles) in enumerate(rows):
        for j in range(cols):
            ax = axes[i, j]
            ax.set_xticks([])
            ax.set_yticks([])
            if j < len(images):
                ax.imshow(images[j], origin="lower", interpolation="nearest")
                ax.set_title(titles[j], fontsize=8)
            else:
                ax.axis("off")
        axes[i, 0].set_ylabel(names[i], fontsize=9, rotation=0, ha="right", va="center")
    # the key in one row when it fits the figure's width, else one entry a line
    key_width = sum(text_inches(len(text), 8) + 0.6 for _, text in COLOUR_KEY)
    fig.legend(
        handles=[Patch(facecolor=c, edgecolor="0.3", label=text) for c, text in COLOUR_KEY],
        loc="outside lower center",
        ncol=len(COLOUR_KEY) if key_width <= size[0] else 1,
        fontsize=8,
        frameon=False,
        title="colour = mix of the three masses",
        title_fontsize=8,
    )
    if one_step:
        title = "one-step predictions (stage 1): each frame from the true frames before it"
        chars = int(size[0] / text_inches(1, 9)) - 2
        fig.suptitle("\n".join(textwrap.wrap(title, chars)), fontsize=9)
    if path is not None:
        save_figure(fig, path, dpi=130)
    return fig


if __name__ == "__main__":
    raise SystemExit(main())
