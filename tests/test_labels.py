"""Runs named by their overrides and stage in tables and figures; figures that read well
(issue 13)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import hydra
import matplotlib
import pytest
import torch
from matplotlib.colors import to_rgb
from omegaconf import OmegaConf
from test_train import compose_train

from dpocc.labels import RunDescription, describe_run, run_labels, wrap_label
from dpocc.report import figure4, load_results, table1
from dpocc.shards import ShardDataset
from dpocc.viz import COLOUR_KEY, figure3

matplotlib.use("Agg")
REPO = Path(__file__).resolve().parents[1]


def _job(root: Path, name: str, model: str, stage: str, overrides: list[str], scale=3.0) -> Path:
    """A job directory as ``python -m dpocc.train`` leaves it, evaluated (fake metrics)."""
    run = root / name
    (run / ".hydra").mkdir(parents=True)
    (run / "eval").mkdir()
    OmegaConf.save(OmegaConf.create(overrides), run / ".hydra" / "overrides.yaml")
    OmegaConf.save({"stage": {"name": stage}, "data": {"root": "unused"}}, run / "config.yaml")
    per = [scale * (1 + 0.1 * k) * 1e-2 for k in range(15)]
    metric = {"mean": sum(per) / 15, "se": 1e-4, "per_step": per, "per_step_se": [1e-4] * 15}
    res = {"model": model, "parameters": 1000, "extrap_start": 5, "step_seconds": 0.1}
    res.update({m: metric for m in ("mse", "dynamic_mse", "dynamic_cell_mse", "is")})
    (run / "eval" / "test_metrics.json").write_text(json.dumps(res))
    return run


# What a sweep's jobs hold in .hydra/overrides.yaml: the swept values and everything typed.
COMMON = ["size=tiny", "debug=fast", "~callbacks.progress=null", "data.root=/d", "threads=1"]


def test_sweep_runs_are_named_by_their_overrides_and_stage(tmp_path):
    runs = []
    for i, (model, alpha) in enumerate(
        [("double_prong", 1), ("double_prong", 10), ("prednet", 1), ("prednet", 10)]
    ):
        cls = {"double_prong": "DoubleProng", "prednet": "PredNet"}[model]
        overrides = [f"model={model}", f"loss.alpha={alpha}", *COMMON]
        runs.append(
            _job(tmp_path, f"{i}_loss.alpha={alpha},model={model}", cls, "one_step", overrides)
        )
    results = load_results(runs)
    labels = [r["label"] for r in results]
    assert labels == [
        "Double-prong, alpha=1, stage 1",
        "Double-prong, alpha=10, stage 1",
        "PredNet, alpha=1, stage 1",
        "PredNet, alpha=10, stage 1",
    ]
    rows = [r for r in table1(results, tmp_path).splitlines()[2:] if r.startswith("|")]
    assert [row.split(" | ")[0] for row in rows] == [f"| {label}" for label in labels]
    fig = figure4(results, tmp_path / "figure4.png")
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert legend == [wrap_label(label, 26) for label in labels]


def test_stage_and_the_networks_own_settings(tmp_path):
    # make demo: stage 2 of every network, each with its own extras; model.* keys belong to one
    # network, so they tell nothing apart across networks; a data.* key does.
    demo = ["experiment=demo", "size=demo", "test_after_fit=false", "hydra.run.dir=x"]
    runs = [
        _job(
            tmp_path, "dp", "DoubleProng", "recursive", [*demo, "model.static_stack_sizes=[2,8,16]"]
        ),
        _job(
            tmp_path, "mim", "MIM", "recursive", [*demo, "data.samples_per_epoch=48", "init_from=c"]
        ),
        _job(tmp_path, "pn", "PredNet", "recursive", [*demo, "model.stack_sizes=[2,8,16]"]),
        _job(tmp_path, "pn1", "PredNet", "one_step", [*demo, "model.stack_sizes=[2,8,16]"]),
    ]
    assert [r["label"] for r in load_results(runs)] == [
        "Double-prong, stage 2",
        "MIM, samples_per_epoch=48, stage 2",
        "PredNet, stage 1",
        "PredNet, stage 2",
    ]
    # within one network a model.* key that differs is shown (a dilation ablation)
    abl = [
        _job(tmp_path / "abl", f"{i}", "DoubleProng", "one_step", [f"model.dynamic_dilation={d}"])
        for i, d in enumerate(["[1,1]", "[1,2]"])
    ]
    assert [r["label"] for r in load_results(abl)] == [
        "Double-prong, dynamic_dilation=[1,1], stage 1",
        "Double-prong, dynamic_dilation=[1,2], stage 1",
    ]


def test_short_keys_stay_whole_when_ambiguous_and_labels_never_repeat():
    runs = [
        RunDescription("PredNet", "recursive", {"model.kernel_size": "3", "grid.kernel_size": "5"}),
        RunDescription("PredNet", "recursive", {"model.kernel_size": "5", "grid.kernel_size": "3"}),
    ]
    assert run_labels(runs) == [
        "PredNet, model.kernel_size=3, grid.kernel_size=5, stage 2",
        "PredNet, model.kernel_size=5, grid.kernel_size=3, stage 2",
    ]
    alike = [RunDescription("MIM", None, {}, "runs/a"), RunDescription("MIM", None, {}, "runs/b")]
    assert run_labels(alike) == ["MIM (a)", "MIM (b)"]
    same_dirs = [RunDescription("MIM", None, {}, "x/a"), RunDescription("MIM", None, {}, "y/a")]
    assert run_labels(same_dirs) == ["MIM (#1)", "MIM (#2)"]
    deleted = [RunDescription("MIM", "one_step", {"loss.x": "\0deleted"}), RunDescription("MIM")]
    assert run_labels(deleted)[0] == "MIM, ~x, stage 1"


def test_wrap_label_breaks_between_parts_first():
    assert wrap_label("Double-prong, alpha=10, stage 1", 18) == "Double-prong,\nalpha=10, stage 1"
    assert wrap_label("PredNet", 18) == "PredNet"
    long = "Double-prong, dynamic_dilation=[1,2], static_stack_sizes=[2,48,96,128], stage 2"
    lines = wrap_label(long, 18).splitlines()
    assert all(len(line) <= 18 for line in lines) and "stage 2" in lines
    assert lines[0] == "Double-prong,"


def _overlap(a, b) -> bool:
    return a.x0 < b.x1 and b.x0 < a.x1 and a.y0 < b.y1 and b.y0 < a.y1


def _texts_clear_of_images(fig) -> None:
    """No row label, title or legend overlaps an image, another label, or the figure's edge."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    page = fig.bbox
    images = [ax.get_window_extent(renderer) for ax in fig.axes if ax.images]
    texts = [ax.yaxis.label for ax in fig.axes if ax.yaxis.label.get_text()]
    texts += [ax.title for ax in fig.axes if ax.title.get_text()]
    boxes = [t.get_window_extent(renderer) for t in texts]
    boxes += [leg.get_window_extent(renderer) for leg in fig.legends]
    if fig._suptitle is not None:
        boxes.append(fig._suptitle.get_window_extent(renderer))
    for i, box in enumerate(boxes):
        assert page.x0 <= box.x0 and box.x1 <= page.x1 and page.y0 <= box.y0 and box.y1 <= page.y1
        assert not any(_overlap(box, img) for img in images), box
        assert not any(_overlap(box, other) for other in boxes[i + 1 :]), box


def test_figure3_row_labels_of_any_length_and_a_colour_key(toy_dataset, tmp_path):
    item = ShardDataset(toy_dataset, "test")[0]
    m = item["masses"]
    long = "Double-prong, dynamic_dilation=[1,2], static_stack_sizes=[2,48,96,128], stage 2"
    preds = {"PredNet, stage 2": m[5:], long: m[5:], "MIM, samples_per_epoch=48, stage 2": m[5:]}
    fig = figure3(m[:5], m[5:], preds, tmp_path / "f3.png", times=(0.1, 0.2, 0.3))
    _texts_clear_of_images(fig)
    row_labels = [ax.yaxis.label.get_text() for ax in fig.axes if ax.yaxis.label.get_text()]
    assert row_labels[2:] == [wrap_label(name, 18) for name in preds]
    (key,) = fig.legends
    entries = {
        t.get_text(): to_rgb(p.get_facecolor())
        for t, p in zip(key.get_texts(), key.get_patches(), strict=True)
    }
    assert entries == {text: colour for colour, text in COLOUR_KEY}
    assert {"occupied, m(O)", "free, m(F)"} <= set(entries)
    assert entries["occupied, m(O)"] == (1.0, 0.0, 0.0) and entries["free, m(F)"] == (0.0, 0.0, 1.0)
    assert any("unknown" in t and c == (0.0, 1.0, 0.0) for t, c in entries.items())


def test_figure4_legend_stands_clear_of_every_curve(tmp_path):
    runs = [
        _job(
            tmp_path,
            f"{i}",
            "PredNet",
            "one_step",
            [f"loss.alpha={a}", f"data.samples_per_epoch={n}"],
        )
        for i, (a, n) in enumerate([(1, 1000), (10, 2000), (100, 4000)])
    ]
    fig = figure4(load_results(runs), tmp_path / "f4.png")
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    (legend,) = fig.legends
    box = legend.get_window_extent(renderer)
    assert all(not _overlap(box, ax.get_window_extent(renderer)) for ax in fig.axes)
    assert fig.bbox.x0 <= box.x0 and box.x1 <= fig.bbox.x1


@pytest.mark.parametrize(("stage", "one_step"), [("one_step", True), ("recursive", False)])
def test_stage1_figure_labels_one_step_predictions(toy_dataset, tmp_path, stage, one_step):
    cfg = compose_train(["model=prednet", "size=tiny", f"stage={stage}", "stage.sequence_length=8"])
    module = hydra.utils.instantiate(cfg.module, _recursive_=False).eval()
    item = ShardDataset(toy_dataset, "val")[0]
    batch = {"masses": item["masses"][None], "mask": item["mask"][None]}
    with torch.no_grad():
        module._figure_batch = batch
        module._figure_pred = module.predict_masses(batch)
    fig = module.validation_figure()
    titles = [ax.title.get_text() for ax in fig.axes if ax.title.get_text()]
    if one_step:
        assert "one-step" in fig.get_suptitle()
        assert not any(t.startswith("+") for t in titles)
        assert "t=0.5 s\n1 step ahead" in titles and "t=0.5 s" in titles
    else:
        assert fig.get_suptitle() == ""
        assert "+0.1 s" in titles and not any("step ahead" in t for t in titles)
    _texts_clear_of_images(fig)


@pytest.mark.slow
def test_a_cross_model_sweep_at_tiny_width(toy_dataset, tmp_path):
    sweep = tmp_path / "sweep"
    args = ["-m", "model=double_prong,prednet", "size=tiny", f"data.root={toy_dataset}"]
    args += ["debug=fast", "~callbacks.progress", "stage.sequence_length=8", "threads=1"]
    args += ["figure_every_n_epochs=0", "test_after_fit=false", f"hydra.sweep.dir={sweep}"]
    res = subprocess.run(
        [sys.executable, "-m", "dpocc.train", *args],
        cwd=tmp_path,
        env={**os.environ, "PYTHONWARNINGS": "ignore"},
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert res.returncode == 0, res.stderr[-3000:]
    jobs = sorted(p for p in sweep.iterdir() if (p / "metrics.json").is_file())
    assert len(jobs) == 2
    counts = {}
    for model in ("double_prong", "prednet"):
        cfg = compose_train([f"model={model}", "size=tiny"])
        net = hydra.utils.instantiate(cfg.model)
        counts[model] = sum(p.numel() for p in net.parameters())
    summaries = [json.loads((j / "metrics.json").read_text()) for j in jobs]
    assert [s["parameters"] for s in summaries] == [counts["double_prong"], counts["prednet"]]
    names = {"DoubleProng": "Double-prong", "PredNet": "PredNet"}
    labels = run_labels(
        [describe_run(j, names[s["model"]]) for j, s in zip(jobs, summaries, strict=True)]
    )
    assert labels == ["Double-prong, stage 1", "PredNet, stage 1"]  # size=tiny: shared by both


def test_gif_names_wrap_to_their_tiles(toy_dataset, tmp_path):
    from PIL import Image, ImageFont

    from dpocc.report import GIF_MIN_TILE_PX, write_gif

    m = ShardDataset(toy_dataset, "test")[0]["masses"]
    long = "Double-prong, dynamic_dilation=[1,2], static_stack_sizes=[2,48,96,128], stage 2"
    preds = {"PredNet, stage 2": m[5:], long: m[5:], "Ego persistence": m[5:]}
    names = write_gif(m[:5], m[5:], preds, tmp_path / "a.gif")
    font = ImageFont.load_default()
    tile = max(3 * m.shape[-1], GIF_MIN_TILE_PX)
    assert all(font.getlength(line) <= tile for lines in names for line in lines)
    assert names[1] == ["PredNet, stage 2"]
    assert len(names[2]) >= 4  # the long name took several lines, the header grew for them
    short = write_gif(m[:5], m[5:], {"PredNet": m[5:]}, tmp_path / "b.gif")
    assert short == [["ground truth"], ["PredNet"]]
    with Image.open(tmp_path / "a.gif") as a, Image.open(tmp_path / "b.gif") as b:
        assert a.size[1] > b.size[1] and a.n_frames == b.n_frames == len(m)
