"""The paper's Table I and Figures 3-4 from evaluated runs: ``python -m dpocc.report RUN ...``.

Inputs are training run directories evaluated by :mod:`dpocc.evaluate` (each holds
``eval/test_metrics.json``) and, optionally, baseline result directories written by
``python -m dpocc.evaluate --baseline NAME ... --out DIR`` (each holds ``test_metrics.json``),
given after ``--baselines`` or among the runs (recognised by their layout); ``--sweep <multirun
dir>`` compares the jobs of a Hydra multirun instead (:mod:`dpocc.sweeps`). Baselines are rows of
Table I (no paper values), dashed grey curves of Figure 4 and rows of Figure 3. Outputs, in
``--out``:

- ``table1.md`` and ``table1.csv``: model, parameters (exact), GFLOP per predicted window and
  predicted windows per second (:mod:`dpocc.cost`, as measured by the evaluation; a footnote
  names the machine of each row), MSE x1e-2, dynamic MSE x1e-3, IS, each
  mean +- standard error over the predicted steps (docs/decisions.md, "Standard errors"), beside the
  paper's values; then, per metric, each row's paired difference to the reference row (the double
  prong) and to the best no-skill baseline, +- its paired standard error over the test windows,
  bold where resolved (|Δ| > 2 SE), from the ``<split>_windows.npz`` beside each result
  (:mod:`dpocc.paired`; rows without one have none, as a footnote says);
- ``table2.md``: per Table I row, AP, ROC AUC, soft IoU and ECE of p(O) against the occupied
  target cells, on all cells and on dynamic cells (``table1.csv`` carries them too), and
  ``reliability.png``, each row's reliability diagram (:mod:`dpocc.metrics`, docs/metrics.md);
- ``figure4.png``: MSE, dynamic MSE and IS against prediction time, one curve per model, the
  legend beside the panels;
- ``curves.png``: each network's validation MSE, dynamic MSE and IS against the optimizer step,
  one row per training stage (the stage-1 run found through the stage-2 run's ``init_from``),
  a star at the lowest validation MSE (the checkpoint that is tested);
- ``figure3_seq<i>.png``: qualitative strips of chosen test windows (inputs, ground truth and each
  model at 0.1, 0.5, 1.0 and 1.5 s) in the paper's colours (occupied red, unknown green, free
  blue) with a key to them, and ``sequence.gif``, one window animated;

Runs are named by their network, the overrides that tell them apart and their training stage
(``PredNet, alpha=10, stage 1``; :mod:`dpocc.labels`), in the table and in every figure.
- ``tb/``: the same figures and table in TensorBoard.

Each table, figure and the GIF is written whole or not at all (:mod:`dpocc.atomic`): a full disk
or a read-only ``--out`` ends the command with one line naming the file, its earlier version kept
unchanged and no temporary file left; the same command again, once there is space, writes them.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import json
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import matplotlib.ticker
import numpy as np
import torch

from dpocc import identity, paired, rundir
from dpocc.atomic import atomic_write, save_figure, storage_errors, write_text
from dpocc.baselines import DISPLAY_NAMES as BASELINE_NAMES
from dpocc.cost import COST_CSV_HEAD, COST_HEAD, cost_cells, cost_csv, cost_note, machine_marks
from dpocc.cost import format_parameters as _params
from dpocc.errors import ConfigError, one_line_errors
from dpocc.horizons import horizon_table
from dpocc.labels import describe_run, run_labels, run_stage, stage_label, wrap_label
from dpocc.occupancy_scores import HIGHER_IS_BETTER
from dpocc.predictors import baseline_keys, is_baseline, network_order, paper_table
from dpocc.viz import BASELINE_STYLE, DISPLAY_NAMES, eogm_to_rgb, figure3, text_inches

__all__ = [
    "DISPLAY_NAMES",
    "PAPER_TABLE",
    "figure3",
    "figure4",
    "load_results",
    "main",
    "reliability_figure",
    "table1",
    "table2",
    "write_gif",
]

# The paper's networks in its order, then those added since (no paper values in Table I).
# Table order and the paper's Table I (params, MSE x1e-2, dynamic MSE x1e-3, IS) by class name:
# dpocc.predictors.
ORDER = network_order()
PAPER_TABLE = paper_table()


def _result_path(run: Path, split: str, baseline: bool) -> Path:
    run_file = rundir.eval_metrics(run, split)
    base_file = run / f"{split}_metrics.json"
    if not baseline and run_file.is_file():
        return run_file
    if base_file.is_file() and (baseline or not (run / rundir.CONFIG).is_file()):
        return base_file
    if baseline:
        raise FileNotFoundError(
            f"{base_file}: missing; score the baseline first: python -m dpocc.evaluate "
            f"--baseline NAME --data DATASET --split {split} --out {run}"
        )
    raise FileNotFoundError(
        f"{run_file}: missing; evaluate the run first: python -m dpocc.evaluate {run}"
    )


def load_results(
    runs: Sequence[str | Path], split: str = "test", baselines: Sequence[str | Path] = ()
) -> list[dict[str, Any]]:
    """Read the results of runs and baselines: the networks in the paper's model order, then
    the baselines (persistence, ego persistence, vacuous, constant velocity).

    Args:
        runs: training run directories (``eval/<split>_metrics.json``); a baseline result
            directory (``<split>_metrics.json``, no ``config.yaml``) is accepted too.
        split: ``test`` or ``val``.
        baselines: baseline result directories (``<split>_metrics.json``).

    Each result gains a ``label`` and ``baseline`` (whether it is a baseline). A network's label
    is its display name, the overrides that tell its run apart from the other networks' and its
    training stage, e.g. ``PredNet, alpha=10, stage 2`` (:func:`dpocc.labels.run_labels`); a
    baseline's is its name, with its directory's name when two baselines share one. Each also
    gains ``windows``, its per-window values (:class:`dpocc.paired.WindowValues`, from
    ``<split>_windows.npz`` beside its JSON, checked against it) or None for results written
    without them, and ``group``, its configuration (:func:`dpocc.paired.config_key`: runs that
    differ only in their seed share one). A network's results in a directory of their own
    (``python -m dpocc.evaluate RUN --out DIR``) are those of the run they name.

    Each result's ``dataset`` is the identity it records (:mod:`dpocc.identity`), or None for
    results written before dpocc recorded it (accepted; a warning names them).

    Raises:
        ConfigError: rows scored on different datasets or on different windows
            (:func:`dpocc.identity.check_one_dataset`), in one line naming two of them.
    """
    results = []
    for run, given_as_baseline in [*((r, False) for r in runs), *((b, True) for b in baselines)]:
        path = _result_path(Path(run), split, given_as_baseline)
        res = json.loads(path.read_text())
        res["run_dir"] = _run_of(Path(run), res)
        res["windows"] = _windows_of(path, split, res)
        res["dataset"] = identity.identity_of(res) or identity.identity_of(
            res["windows"].meta if res["windows"] is not None else None
        )
        res["baseline"] = is_baseline(str(res.get("model"))) and not res.get("checkpoint")
        if given_as_baseline and not res["baseline"]:
            raise ConfigError(
                f"{path}: model {res.get('model')!r} is not a baseline "
                f"({', '.join(baseline_keys())})"
            )
        results.append(res)
    networks = [r for r in results if not r["baseline"]]
    descriptions = [
        describe_run(r["run_dir"], DISPLAY_NAMES.get(r["model"]) or r["model"]) for r in networks
    ]
    for r, label, d in zip(networks, run_labels(descriptions), descriptions, strict=True):
        r["label"] = label
        r["group"] = paired.config_key(d.name, d.stage, d.overrides)
    bases = [r for r in results if r["baseline"]]
    names = [BASELINE_NAMES[r["model"]] for r in bases]
    for r, name in zip(bases, names, strict=True):
        r["label"] = name if names.count(name) == 1 else f"{name} ({Path(r['run_dir']).name})"
        r["group"] = ("baseline", r["model"], r["run_dir"])
    rank = {m: i for i, m in enumerate(ORDER)}
    base_rank = {m: i for i, m in enumerate(baseline_keys())}

    def key(r: dict[str, Any]) -> tuple[int, int, str]:
        if r["baseline"]:
            return (1, base_rank[r["model"]], r["label"])
        return (0, rank.get(r["model"], len(ORDER)), r["label"])

    results = sorted(results, key=key)
    identity.check_one_dataset(results)
    return results


def _run_of(directory: Path, res: dict[str, Any]) -> str:
    """The training run of a result in ``directory``: ``directory`` itself, or, for a network's
    results evaluated into a directory of their own (no ``config.yaml`` there), the run its
    ``run_dir`` names where that holds one."""
    named = res.get("run_dir")
    if (directory / rundir.CONFIG).is_file() or not res.get("checkpoint") or not named:
        return str(directory)
    return str(named) if (Path(named) / rundir.CONFIG).is_file() else str(directory)


def _windows_of(path: Path, split: str, res: dict[str, Any]) -> paired.WindowValues | None:
    """The per-window values beside the results file ``path``, checked against ``res``; None
    when there are none (results written before dpocc kept them)."""
    wpath = paired.windows_path(path.parent, split)
    if not wpath.is_file():
        return None
    windows = paired.load_windows(wpath)
    paired.check_results(windows, res, str(path))
    return windows


def _pm(metric: dict[str, Any], scale: float, digits: int = 2) -> str:
    return f"{metric['mean'] * scale:.{digits}f} ± {metric['se'] * scale:.{digits}f}"


# The baselines of table_horizons.md (dpocc.horizons): the one that copies the last frame and the
# one that moves objects; a network must beat both before it can be said to predict motion.
HORIZON_BASELINES = ("persistence", "constant_velocity")
# The sampling standard errors (over the test windows) in table1.csv: metric, scale.
WINDOW_SE_COLUMNS = (("mse", 1e2), ("dynamic_mse", 1e3), ("is", 1.0))


def _window_se(result: dict[str, Any], key: str, scale: float) -> float | None:
    se = result[key].get("window_se")  # results written before it was measured lack it
    return None if se is None else se * scale


# The paired differences of Table I (dpocc.paired): metric, title, scale, scale's name.
PAIRED_COLUMNS = (
    ("mse", "MSE", 1e2, "×1e-2"),
    ("dynamic_mse", "dynamic MSE", 1e3, "×1e-3"),
    ("is", "IS", 1.0, ""),
)


def _scale_suffix(scale_name: str) -> str:
    return f"_x{scale_name[1:]}" if scale_name else ""


def table1(results: list[dict[str, Any]], out_dir: Path) -> str:
    """Write ``table1.md`` / ``table1.csv``; return the Markdown.

    The ``±`` of the Markdown is the paper's: the standard error over the 15 predicted steps,
    which measures how the metric grows with the horizon. The CSV adds the sampling standard
    error over the test windows (``*_window_se``), which shrinks with more windows.

    After ``params`` (exact, thousands separated), each row's cost as its evaluation measured it
    (``cost`` of its JSON, :mod:`dpocc.cost`): GFLOP (1e9 FLOPs) per predicted window and
    predicted windows per second, marked ``[a]``, ``[b]``... by machine when rows were measured
    on several; a footnote names the machine(s) and the rows without a ``cost`` (empty cells).
    The CSV has the FLOPs unscaled, the rate, the device, machine, threads and batch size.

    After the paper's columns, per metric, the paired difference (:mod:`dpocc.paired`) to the
    reference row (the double prong) and to the best no-skill baseline, ± the paired standard
    error over the windows, bold where resolved (|Δ| > 2 SE); a footnote says what they are and
    which rows have none (results without per-window values). The CSV carries the same numbers
    (``*_diff_ref*``, ``*_diff_baseline*``, ``*_resolved``)."""
    metrics = [m for m, _, _, _ in PAIRED_COLUMNS]
    comparison = paired.compare(
        [{**r, "windows": r.get("windows"), "group": r.get("group", r["label"])} for r in results],
        metrics,
    )
    shown = bool(comparison.windows)  # no row with per-window values: no Δ columns
    paired_head = "".join(
        f" Δ {title} vs ref {unit} | Δ {title} vs best baseline {unit} |".replace("  ", " ")
        for _, title, _, unit in (PAIRED_COLUMNS if shown else ())
    )
    costs = [r.get("cost") for r in results]  # results evaluated before dpocc measured it: None
    marks = machine_marks(costs)
    head = (
        "| model | params | "
        + " | ".join(COST_HEAD)
        + " | MSE ×1e-2 ↓ | dynamic MSE ×1e-3 ↓ | IS ↓ | paper MSE ×1e-2 | "
        "paper dynamic MSE ×1e-3 | paper IS |"
        + paired_head
        + "\n|---|---|---|---|---|---|---|---|---|---|"
        + "---|" * (2 * len(PAIRED_COLUMNS) * shown)
        + "\n"
    )
    rows, csv_rows = [], []
    best = {
        key: min(
            (r[key]["mean"] for r in results if isinstance(r[key].get("mean"), int | float)),
            default=None,
        )
        for key in ("mse", "dynamic_mse", "is")
    }

    def cell(r: dict[str, Any], key: str, scale: float) -> str:
        text = _pm(r[key], scale)
        return f"**{text}**" if r[key].get("mean") == best[key] else text

    for i, r in enumerate(results):
        # the paper's values are of its stage-2 networks: not repeated on stage-1 rows
        paper = PAPER_TABLE.get(r["model"], ("", None, None, None))
        if not r["baseline"] and run_stage(r["run_dir"]) == "one_step":
            paper = ("", None, None, None)
        paper_cells = [f"{v:.2f}" if v is not None else "" for v in paper[1:]]
        diff_cells = []
        diff_csv: list[Any] = []
        for m, _, scale, _ in PAIRED_COLUMNS:
            to_ref, to_base = comparison.to_reference[i][m], comparison.to_baseline[i][m]
            diff_cells += [
                paired.format_difference(to_ref, scale),
                paired.format_difference(to_base, scale),
            ]
            diff_csv += [
                *paired.csv_difference(to_ref, scale),
                *paired.csv_difference(to_base, scale),
                comparison.best_baseline[m] or "",
            ]
        rows.append(
            f"| {r['label']} | {_params(r['parameters'])} | "
            + " | ".join(cost_cells(costs[i], marks))
            + f" | {cell(r, 'mse', 1e2)} | "
            f"{cell(r, 'dynamic_mse', 1e3)} | {cell(r, 'is', 1.0)} | "
            + " | ".join(paper_cells)
            + "".join(f" | {cell}" for cell in (diff_cells if shown else ()))
            + " |"
        )
        csv_rows.append(
            [
                r["label"],
                r["parameters"],
                *cost_csv(costs[i]),
                r["mse"]["mean"] * 1e2,
                r["mse"]["se"] * 1e2,
                r["dynamic_mse"]["mean"] * 1e3,
                r["dynamic_mse"]["se"] * 1e3,
                r["is"]["mean"],
                r["is"]["se"],
                *paper[1:],
                *(_window_se(r, key, scale) for key, scale in WINDOW_SE_COLUMNS),
                comparison.reference or "",
                comparison.seeds[i],
                *diff_csv,
                *_occupancy_csv(r),
            ]
        )
    notes = [
        "↓: lower is better. **Bold** in the MSE, dynamic MSE and IS columns: the lowest of "
        "the table; ± there: the standard error over the 15 predicted steps, as the paper's.",
        *paired.notes(comparison, {m: t for m, t, _, _ in PAIRED_COLUMNS}),
    ]
    notes.append(cost_note(costs, [r["label"] for r in results]))
    md = head + "\n".join(rows) + "\n" + "".join(f"\n{note}\n" for note in notes)
    write_text(out_dir / "table1.md", md)
    paired_csv_head = []
    for m, _, _, unit in PAIRED_COLUMNS:
        sfx = _scale_suffix(unit)
        for other in ("ref", "baseline"):
            paired_csv_head += [
                f"{m}_diff_{other}{sfx}",
                f"{m}_diff_{other}_se{sfx}",
                f"{m}_diff_{other}_resolved",
            ]
        paired_csv_head.append(f"{m}_best_baseline")
    with atomic_write(out_dir / "table1.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(
            [
                "model",
                "parameters",
                *COST_CSV_HEAD,
                "mse_x1e-2",
                "mse_se_x1e-2",
                "dynamic_mse_x1e-3",
                "dynamic_mse_se_x1e-3",
                "is",
                "is_se",
                "paper_mse_x1e-2",
                "paper_dynamic_mse_x1e-3",
                "paper_is",
                "mse_window_se_x1e-2",
                "dynamic_mse_window_se_x1e-3",
                "is_window_se",
                "reference",
                "seeds",
                *paired_csv_head,
                *OCCUPANCY_CSV_HEAD,
            ]
        )
        w.writerows(csv_rows)
    return md


# Table II: the occupancy scores (dpocc.metrics.OCCUPANCY_NAMES), title, higher is better.
TABLE2_COLUMNS = tuple(
    (f"{prefix}{score}", f"{title}{where}", HIGHER_IS_BETTER[score])
    for prefix, where in (("", ""), ("dynamic_", " dyn."))
    for score, title in (("ap", "AP"), ("auc", "AUC"), ("soft_iou", "soft IoU"), ("ece", "ECE"))
)
OCCUPANCY_CSV_HEAD = tuple(
    f"{name}{suffix}" for name, _, _ in TABLE2_COLUMNS for suffix in ("", "_se", "_pooled")
)


def _occupancy_csv(result: dict[str, Any]) -> list[Any]:
    """A row's occupancy scores for ``table1.csv``: mean over the steps, SE over the steps and
    the value pooled over the horizon; empty for results written before them."""
    out: list[Any] = []
    for name, _, _ in TABLE2_COLUMNS:
        m = result.get(name)
        out += ["", "", ""] if m is None else [m["mean"], m["se"], m.get("pooled", "")]
    return out


def table2(results: list[dict[str, Any]], out_dir: Path) -> str:
    """Write ``table2.md``, the occupancy scores of every Table I row: AP, ROC AUC, soft IoU and
    ECE of p(O) against the occupied target cells, on all cells and on the target's dynamic
    cells, each the mean over the predicted steps ± the SE over the steps (Table I's
    convention); return the Markdown. Rows without them (older results) have empty cells."""
    head = "| model | " + " | ".join(t for _, t, _ in TABLE2_COLUMNS) + " |\n"
    head += "|---|" + "---|" * len(TABLE2_COLUMNS) + "\n"
    better = "| better | " + " | ".join("higher" if h else "lower" for _, _, h in TABLE2_COLUMNS)
    rows = [better + " |"]
    missing = []
    for r in results:
        cells = []
        for name, _, _ in TABLE2_COLUMNS:
            m = r.get(name)
            cells.append("" if m is None else _pm(m, 1.0, 3))
        if all(c == "" for c in cells):
            missing.append(r["label"])
        rows.append(f"| {r['label']} | " + " | ".join(cells) + " |")
    notes = [
        "p(O) scored as the probability that a cell is occupied: the target is occupied where "
        "its p(O) >= 0.85 (the IS threshold); dyn. = on the target's dynamic cells only. AP and "
        "AUC are torchmetrics' binned versions (200 thresholds); ECE over 10 equal-width bins, "
        "count-weighted. Each value is over the pooled cells of a step, then mean ± SE over the "
        "steps; a vacuous prediction scores AUC 0.5, AP the positive rate "
        "(docs/metrics.md).",
    ]
    if missing:
        notes.append("No occupancy scores for " + ", ".join(missing) + " (evaluate them again).")
    md = head + "\n".join(rows) + "\n" + "".join(f"\n{n}\n" for n in notes)
    write_text(out_dir / "table2.md", md)
    return md


def reliability_figure(results: list[dict[str, Any]], path: Path) -> plt.Figure | None:
    """The reliability diagram of every row (networks and baselines), one panel each: per bin
    of predicted p(O), the observed occupied fraction of its cells (all cells and dynamic
    cells), the diagonal of perfect calibration, and the bins' cell counts (bars, log scale,
    right axis). None when no row has them."""
    rows = [r for r in results if "ece" in r and "reliability" in r["ece"]]
    if not rows:
        return None
    ncols = min(3, len(rows))
    nrows = -(-len(rows) // ncols)
    fig, axes = plt.subplots(
        nrows, ncols, figsize=(4.2 * ncols, 3.9 * nrows), squeeze=False, layout="constrained"
    )
    for ax, r in zip(axes.flat, rows, strict=False):
        rel = r["ece"]["reliability"]
        edges = np.asarray(rel["edges"], dtype=float)
        centres = 0.5 * (edges[:-1] + edges[1:])
        counts = ax.twinx()
        counts.bar(centres, rel["count"], width=np.diff(edges) * 0.9, color="0.85", zorder=0)
        counts.set_yscale("log")
        counts.set_ylim(0.8, max(10.0, 3.0 * max(rel["count"])))  # bars from 1 up
        counts.yaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        counts.set_ylabel("cells per bin, all cells (bars)", fontsize=8, color="0.4")
        counts.tick_params(labelsize=7, colors="0.4")
        ax.set_zorder(counts.get_zorder() + 1)
        ax.patch.set_visible(False)
        ax.plot([0, 1], [0, 1], color="0.3", ls=":", lw=1, label="calibrated")
        for key, name, style in (("ece", "all cells", "o-"), ("dynamic_ece", "dynamic", "s--")):
            rr = r.get(key, {}).get("reliability")
            if rr is None:
                continue
            x = np.asarray(rr["mean_pred"], dtype=float)
            y = np.asarray(rr["observed"], dtype=float)
            ece = r[key].get("pooled", r[key]["mean"])
            ax.plot(x, y, style, ms=4, label=f"{name} (ECE {ece:.3f})")
        ax.set_xlim(0, 1)
        ax.set_ylim(-0.02, 1.02)
        ax.set_xlabel("predicted p(O) (bin mean)", fontsize=8)
        ax.set_ylabel("observed occupied fraction", fontsize=8)
        ax.set_title(wrap_label(r["label"], 40), fontsize=9)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper left")
    for ax in list(axes.flat)[len(rows) :]:
        ax.set_visible(False)
    save_figure(fig, path, dpi=130)
    return fig


LEGEND_WIDTH = 26  # characters per line of a Figure 4 legend entry


def figure4(results: list[dict[str, Any]], path: Path) -> plt.Figure:
    """MSE, dynamic MSE and IS against prediction time, one curve (+- SE band) per model;
    baselines are dashed grey curves. The legend stands right of the panels, never over a
    curve; long labels wrap and the figure grows to fit them."""
    legend_labels = [wrap_label(r["label"], LEGEND_WIDTH) for r in results]
    lines = sum(label.count("\n") + 1 for label in legend_labels)
    longest = max((len(x) for label in legend_labels for x in label.splitlines()), default=0)
    width = 12.0 + text_inches(longest, 8) + 0.8
    height = max(3.8, 0.19 * lines + 0.9)
    fig, axes = plt.subplots(1, 3, figsize=(width, height), layout="constrained")
    panels = (("mse", "MSE", 1.0), ("dynamic_mse", "dynamic MSE", 1.0), ("is", "IS", 1.0))
    for ax, (key, title, scale) in zip(axes, panels, strict=True):
        for r in results:
            mean = np.asarray(r[key]["per_step"], dtype=float) * scale
            se = np.nan_to_num(np.asarray(r[key]["per_step_se"], dtype=float)) * scale
            t = (np.arange(len(mean)) + 1) * float(r.get("step_seconds", 0.1))
            if r.get("baseline"):
                style = BASELINE_STYLE.get(r["model"], {"color": "0.5", "marker": "."})
                ax.plot(t, mean, ls="--", lw=1.2, ms=3, label=r["label"], **style)
                ax.fill_between(t, mean - se, mean + se, color=style["color"], alpha=0.1)
            else:
                ax.plot(t, mean, marker="o", ms=3, label=r["label"])
                ax.fill_between(t, mean - se, mean + se, alpha=0.2)
        ax.set_xlabel("prediction time (s)")
        if key != "dynamic_mse":  # the vacuous rows sit far above the rest
            ax.set_yscale("log")
        ax.set_title(title)
        ax.grid(alpha=0.3)
    fig.legend(
        axes[0].get_lines(), legend_labels, loc="outside right upper", fontsize=8, frameon=False
    )
    save_figure(fig, path, dpi=130)
    return fig


def _init_run(init: Path, run: Path) -> Path | None:
    """The run directory of an ``init_from`` checkpoint (``<run>/checkpoints/<file>.ckpt``); a
    relative path was relative to where training ran: here, or a folder above ``run``."""
    bases = [Path("/")] if init.is_absolute() else [Path.cwd(), *run.resolve().parents]
    for base in bases:
        parent = (base / init).parent.parent
        if (parent / rundir.CONFIG).is_file():
            return parent
    return None


def _stage_runs(run_dir: str | Path) -> list[Path]:
    """The runs that made ``run_dir``: its stage-1 run first (the run its ``init_from``
    checkpoint lies in), then itself."""
    from omegaconf import OmegaConf

    run = Path(run_dir)
    chain = [run]
    while (chain[0] / rundir.CONFIG).is_file() and len(chain) < 4:
        init = OmegaConf.load(chain[0] / rundir.CONFIG).get("init_from")
        if not init:
            break
        parent = _init_run(Path(str(init)), chain[0])
        if parent is None:
            break
        chain.insert(0, parent)
    return chain


def validation_curves(run_dir: str | Path) -> dict[str, dict[str, tuple[list[int], list[float]]]]:
    """The validation metrics a run logged to TensorBoard (``<run>/tb``) at each validation:
    ``{metric: {"steps": [...], "values": [...]}}`` for ``val/mse``, ``val/dynamic_mse``,
    ``val/is``; steps are optimizer steps."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(Path(run_dir) / "tb"), size_guidance={"scalars": 0})
    acc.Reload()
    tags = set(acc.Tags().get("scalars", []))
    curves = {}
    for metric in ("mse", "dynamic_mse", "is"):
        tag = f"val/{metric}"
        events = acc.Scalars(tag) if tag in tags else []
        curves[metric] = {"steps": [e.step for e in events], "values": [e.value for e in events]}
    return curves


def figure_curves(results: list[dict[str, Any]], path: Path) -> plt.Figure:
    """Validation MSE, dynamic MSE and IS against the optimizer step, one row per training
    stage, one curve per network (its stage-1 run found through ``init_from``); a star marks
    each run's lowest validation MSE (the checkpoint that is tested)."""
    from dpocc.labels import STAGE_NAMES

    networks = [r for r in results if not r["baseline"]]
    chains = [[(run_stage(run), run) for run in _stage_runs(r["run_dir"])] for r in networks]
    order = {name: i for i, name in enumerate(STAGE_NAMES)}
    stages = sorted(
        {st for c in chains for st, _ in c}, key=lambda st: (order.get(st, 99), str(st))
    )
    fig, axes = plt.subplots(
        len(stages), 3, figsize=(13.5, 3.2 * len(stages) + 0.6), layout="constrained", squeeze=False
    )
    panels = (
        ("mse", "validation MSE"),
        ("dynamic_mse", "validation dynamic MSE"),
        ("is", "validation IS"),
    )
    for row, st in enumerate(stages):
        for col, (_, title) in enumerate(panels):
            ax = axes[row, col]
            ax.set_title(f"{title}, {stage_label(st) or 'stage unknown'}")
            ax.set_xlabel("optimizer step")
            ax.grid(alpha=0.3)
            ax.ticklabel_format(axis="y", useOffset=False)  # no "1e-7+2.5299e-2" on flat curves
    legend: dict[str, Any] = {}
    for k, (r, chain) in enumerate(zip(networks, chains, strict=True)):
        colour = f"C{k}"
        label = r["label"]  # the network's, without the stage its last run was trained in
        last = stage_label(chain[-1][0])
        if last and label.endswith(f", {last}"):
            label = label[: -len(last) - 2]
        for st, run in chain:
            curves = validation_curves(run)
            best = curves["mse"]["values"]
            for col, (metric, _) in enumerate(panels):
                ax = axes[stages.index(st), col]
                steps, values = curves[metric]["steps"], curves[metric]["values"]
                (line,) = ax.plot(steps, values, marker="o", ms=3, color=colour)
                legend.setdefault(label, line)
                if best:
                    i = int(np.nanargmin(best))
                    ax.plot(steps[i], values[i], marker="*", ms=11, color=colour, mec="k", mew=0.5)
    labels = [wrap_label(name, LEGEND_WIDTH) for name in legend]
    fig.legend(list(legend.values()), labels, loc="outside right upper", fontsize=8, frameon=False)
    save_figure(fig, path, dpi=130)
    return fig


def _load_module(run_dir: str, extrap_start: int) -> Any:
    from dpocc.forecaster import load_forecaster

    ckpt = rundir.find_checkpoint(Path(run_dir), "best")
    module = load_forecaster(ckpt)
    module.configure_evaluation(extrap_start)
    return module.eval()


GIF_MIN_TILE_PX = 112  # narrowest tile of the GIF, so that names wrap into readable lines


def _fit_lines(text: str, width_px: float, font: Any) -> list[str]:
    """``text`` wrapped (:func:`dpocc.labels.wrap_label`) into lines no wider than
    ``width_px`` pixels in ``font``."""
    for chars in range(len(text), 3, -1):
        lines = wrap_label(text, chars).splitlines()
        if all(font.getlength(line) <= width_px for line in lines):
            return lines
    return wrap_label(text, 3).splitlines()


def write_gif(
    inputs: torch.Tensor,
    truth: torch.Tensor,
    predictions: dict[str, torch.Tensor],
    path: Path,
    scale: int = 3,
    frame_ms: int = 200,
    step_seconds: float = 0.1,
) -> list[list[str]]:
    """Animate one window: ground truth beside each model, inputs first, then predictions.

    Each tile's name is wrapped to the tile's width above it (the header grows with the
    longest), the frame's time on a line of its own. Returns the name lines of each tile.
    """
    from PIL import Image, ImageDraw, ImageFont

    font = ImageFont.load_default()
    h, w = inputs.shape[-2:]
    scale = max(scale, -(-GIF_MIN_TILE_PX // w))
    tile, gap = w * scale, 6
    names = [_fit_lines(n, tile - 2, font) for n in ["ground truth", *predictions]]
    line_h = int(font.getbbox("Ag")[3]) + 3
    top = line_h * (1 + max(len(lines) for lines in names)) + 4
    frames = []
    seq_true = torch.cat([inputs, truth])
    for t in range(len(seq_true)):
        tiles = [eogm_to_rgb(seq_true[t])]
        for pred in predictions.values():
            k = t - len(inputs)
            tiles.append(eogm_to_rgb(pred[k]) if k >= 0 else eogm_to_rgb(inputs[t]))
        tiles = [np.flipud(np.asarray(x)) for x in tiles]
        canvas = np.full((h * scale + top, len(tiles) * (tile + gap), 3), 255, dtype=np.uint8)
        for i, image in enumerate(tiles):
            img = (np.clip(image, 0, 1) * 255).astype(np.uint8).repeat(scale, 0).repeat(scale, 1)
            canvas[top:, i * (tile + gap) : i * (tile + gap) + tile] = img
        im = Image.fromarray(canvas)
        draw = ImageDraw.Draw(im)
        k = t - len(inputs) + 1
        phase = f"input t={k - 1}" if k <= 0 else f"prediction +{k * step_seconds:.1f} s"
        draw.text((2, 2), phase, fill=(0, 0, 0), font=font)
        for i, lines in enumerate(names):
            for j, line in enumerate(lines):
                xy = (i * (tile + gap) + 1, 2 + line_h * (j + 1))
                draw.text(xy, line, fill=(0, 0, 0), font=font)
        frames.append(im)
    with atomic_write(path, "wb") as fh:
        frames[0].save(
            fh, format="GIF", save_all=True, append_images=frames[1:], duration=frame_ms, loop=0
        )
    return names


def build_report(
    runs: Sequence[str | Path],
    out_dir: str | Path,
    *,
    sequences: Sequence[int] = (0,),
    gif_sequence: int | None = None,
    data_root: str | None = None,
    baselines: Sequence[str | Path] = (),
) -> dict[str, Any]:
    """Write Table I, Figure 4, Figure 3 strips, a GIF and TensorBoard copies.

    Args:
        runs: evaluated training run directories (baseline result directories accepted too).
        out_dir: output directory.
        sequences: test windows drawn in Figure 3.
        gif_sequence: test window of the GIF (default: the first of ``sequences``).
        data_root: dataset of the Figure 3 windows (default: the dataset the results were
            scored on, else the first network run's ``data.root``; needed when there are only
            baselines written before results recorded their dataset).
        baselines: baseline result directories (``python -m dpocc.evaluate --baseline``).

    Returns:
        Paths written: ``table``, ``table2``, ``figure4``, ``reliability`` (with occupancy
        scores), ``curves`` (with networks), ``figure3`` (list), ``gif``; and ``rows``, the
        labels of the Figure 3 prediction rows.
    """
    from omegaconf import OmegaConf
    from torch.utils.tensorboard import SummaryWriter

    from dpocc.baselines import predict as baseline_predict
    from dpocc.shards import ShardDataset

    out = Path(out_dir)
    results = load_results(runs, baselines=baselines)
    if not results:
        raise ConfigError("nothing to report: give run directories and/or --baselines")
    out.mkdir(parents=True, exist_ok=True)
    networks = [r for r in results if not r["baseline"]]
    md = table1(results, out)
    md2 = table2(results, out)
    md3 = horizon_table(
        [{**r, "group": r.get("group", r["label"])} for r in results], HORIZON_BASELINES
    )
    if md3:
        (out / "table_horizons.md").write_text(md3)
        print(md3)
    fig4 = figure4(results, out / "figure4.png")
    reliability = reliability_figure(results, out / "reliability.png")
    writer = SummaryWriter(str(out / "tb"))
    writer.add_text("table1", md)
    writer.add_figure("figure4", fig4)
    writer.add_text("table2", md2)
    if md3:
        writer.add_text("table_horizons", md3)
    if reliability is not None:
        writer.add_figure("reliability", reliability)
        plt.close(reliability)
    if networks:
        curves = figure_curves(results, out / "curves.png")
        writer.add_figure("validation_curves", curves)
        plt.close(curves)
    extrap = int((networks or results)[0].get("extrap_start") or 5)
    for r in results:
        if r["baseline"] and r["extrap_start"] != extrap:
            raise ConfigError(
                f"{r['run_dir']}: the baseline was scored with extrap_start {r['extrap_start']}, "
                f"the report uses {extrap}; score it again with --extrap-start {extrap}"
            )
    roots = [r["dataset"]["root"] for r in results if r["dataset"] is not None]
    scored_on = next((root for root in roots if Path(root).is_dir()), None)
    if data_root is None and not networks and scored_on is None:
        raise ConfigError("a report of baselines only needs --data-root (the dataset they scored)")
    root = (
        data_root
        or scored_on
        or OmegaConf.load(Path(networks[0]["run_dir"]) / rundir.CONFIG).data.root
    )
    ds = ShardDataset(root, split="test")
    written = {
        "table": str(out / "table1.md"),
        "table2": str(out / "table2.md"),
        **({"table_horizons": str(out / "table_horizons.md")} if md3 else {}),
        "figure4": str(out / "figure4.png"),
        "figure3": [],
    }
    if reliability is not None:
        written["reliability"] = str(out / "reliability.png")
    if networks:
        written["curves"] = str(out / "curves.png")
    gif_idx = sequences[0] if gif_sequence is None else gif_sequence
    modules = {r["label"]: _load_module(r["run_dir"], extrap) for r in networks}
    base_rows = {r["label"]: r["model"] for r in results if r["baseline"]}
    written["rows"] = [*modules, *base_rows]
    for idx in dict.fromkeys([*sequences, gif_idx]):
        if not 0 <= idx < len(ds):
            raise ConfigError(f"sequence {idx} is outside the test split (0..{len(ds) - 1})")
        item = ds[idx]
        batch = {"masses": item["masses"][None], "mask": item["mask"][None]}
        with torch.no_grad():
            preds = {name: m.predict_masses(batch)[0] for name, m in modules.items()}
            for label, model in base_rows.items():
                pred = baseline_predict(
                    model,
                    item["masses"][None],
                    item["poses"][None],
                    ds.manifest,
                    extrap,
                    mask=item["mask"][None],
                )
                preds[label] = pred[0]
        inputs, truth = item["masses"][:extrap], item["masses"][extrap:]
        if idx in sequences:
            path = out / f"figure3_seq{idx}.png"
            fig = figure3(inputs, truth, preds, path)
            writer.add_figure(f"figure3/seq{idx}", fig)
            plt.close(fig)
            written["figure3"].append(str(path))
        if idx == gif_idx:
            write_gif(inputs, truth, preds, out / "sequence.gif")
            written["gif"] = str(out / "sequence.gif")
    writer.close()
    plt.close(fig4)
    return written


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m dpocc.report", description=__doc__.split("\n")[0])
    p.add_argument("runs", nargs="*", type=Path, help="evaluated training run directories")
    p.add_argument(
        "--baselines",
        nargs="+",
        type=Path,
        default=[],
        help="baseline result directories (python -m dpocc.evaluate --baseline ... --out DIR)",
    )
    p.add_argument("--out", type=Path, default=Path("reports/latest"))
    p.add_argument("--sequences", type=int, nargs="+", default=[0], help="test windows for Fig. 3")
    p.add_argument("--gif-sequence", type=int, default=None)
    p.add_argument("--data-root", default=None)
    p.add_argument(
        "--sweep",
        type=Path,
        default=None,
        help="a multirun directory: one table and one plot of its jobs (dpocc.sweeps)",
    )
    args = p.parse_args(argv)
    if args.sweep is not None:
        if args.runs or args.baselines:
            p.error("--sweep takes the multirun directory alone (no runs, no --baselines)")
        with one_line_errors("dpocc.report"), storage_errors(args.out), _no_empty_out(args.out):
            _sweep_main(args)
        return
    if not args.runs and not args.baselines:
        p.error("give evaluated run directories and/or --baselines DIR ...")
    with one_line_errors("dpocc.report"), storage_errors(args.out), _no_empty_out(args.out):
        _main(args)


@contextlib.contextmanager
def _no_empty_out(out: Path) -> Iterator[None]:
    """On any failure inside, remove the empty folders under ``out`` that this command made,
    and ``out`` itself when it did not exist before and is left empty; files are kept."""
    existed = out.exists()
    before = {p for p in out.rglob("*") if p.is_dir()} if existed else set()
    try:
        yield
    except BaseException:
        if out.is_dir():
            made = sorted(
                (p for p in out.rglob("*") if p.is_dir() and p not in before),
                key=lambda p: len(p.parts),
                reverse=True,
            )
            for folder in [*made, *([] if existed else [out])]:
                with contextlib.suppress(OSError):
                    folder.rmdir()  # only an empty folder goes
        raise


def _sweep_main(args: argparse.Namespace) -> None:
    from dpocc.sweeps import sweep_report

    written = sweep_report(args.sweep, args.out)
    print(Path(written["table"]).read_text())
    print(f"table: {written['table']} (and .csv); plot: {written['plot']}")


def _main(args: argparse.Namespace) -> None:
    written = build_report(
        args.runs,
        args.out,
        sequences=args.sequences,
        gif_sequence=args.gif_sequence,
        data_root=args.data_root,
        baselines=args.baselines,
    )
    print((args.out / "table1.md").read_text())
    print(
        f"figures: {args.out}/ (figure4.png, {len(written['figure3'])} figure3 strip(s), "
        f"sequence.gif); TensorBoard: tensorboard --logdir {args.out / 'tb'}"
    )


if __name__ == "__main__":
    main()
