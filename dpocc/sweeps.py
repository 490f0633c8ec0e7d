"""A Hydra multirun as one comparison: ``python -m dpocc.report --sweep <multirun dir> --out DIR``.

A multirun directory (``hydra.sweep.dir``) holds one directory per job. A job trained one stage
(``metrics.json`` in the job's directory) or several (``stages=[one_step,recursive]``: one run
per stage in ``<job>/<stage>/``); its row is its last finished stage. Written to ``--out``:

- ``sweep.md`` and ``sweep.csv``: one row per job: its number, the values of every override
  that differs between the jobs (the swept values), the network, stage, parameters (exact),
  GFLOP per predicted window and predicted windows per second (:mod:`dpocc.cost`, measured by
  the test that gave the row's test metrics; a footnote names the machines), epochs trained,
  and the validation and test MSE, dynamic MSE and IS, each mean ± standard error (Table I's:
  over the predicted steps; the CSV adds ``*_window_se``, the sampling error over the windows,
  where the run's evaluation measured it).
  Validation metrics are those of the epoch with the lowest val/mse (the checkpoint the test
  scores; ``val_best`` of ``metrics.json``). Test metrics come from ``metrics.json``
  (``test_after_fit``) or ``eval/test_metrics.json`` (``python -m dpocc.evaluate <run>``).
  Below the jobs, the no-skill baselines (:mod:`dpocc.baselines`) scored on the same
  validation and test windows of the jobs' dataset (into ``<out>/baselines/``);
- ``sweep.png``: each metric against the swept value (validation and test, ± standard error,
  the baselines' test values as dashed lines); with several swept keys, against the job.

After the test metrics, per metric, the paired difference on the test windows
(:mod:`dpocc.paired`) of each row to the reference job (the first double-prong job, else the
first job) and to the best baseline, ± its paired standard error, bold where resolved
(|Δ| > 2 SE); jobs that differ only in their seed are averaged over their seeds first. A job's
per-window values are ``<run>/test_windows.npz`` (its own test after training) or
``<run>/eval/test_windows.npz`` (``python -m dpocc.evaluate``); a job without them has no Δ,
as the footnote under the table says. ``sweep.csv`` has the same numbers, unscaled.

Jobs and baselines scored on different datasets (another ``config_hash`` or grid) or on different
test windows are refused in one line naming two of them and their datasets
(:func:`dpocc.identity.check_one_dataset`); results that do not record their dataset (written
before dpocc did) are accepted, a warning names them. A job without a finished run is listed on
the console and left out. ``python -m dpocc.report --sweep`` that fails leaves no empty folder
it made under ``--out``. Each file is written whole or not at all (:mod:`dpocc.atomic`; a full or
read-only disk is one line naming it).
"""

from __future__ import annotations

import csv
import json
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.ticker import NullFormatter, ScalarFormatter
from omegaconf import OmegaConf

from dpocc import identity, paired, rundir
from dpocc.atomic import atomic_write, save_figure, write_text
from dpocc.cost import (
    COST_CSV_HEAD,
    COST_HEAD,
    cost_cells,
    cost_csv,
    cost_note,
    format_parameters,
    machine_marks,
)
from dpocc.errors import ConfigError
from dpocc.labels import STAGE_NAMES, describe_run, varying_keys

__all__ = ["SWEEP_METRICS", "find_jobs", "sweep_report"]

# (metric, column title, scale) of the table and the plot's panels.
SWEEP_METRICS = (
    ("mse", "MSE ×1e-2", 1e2),
    ("dynamic_mse", "dynamic MSE ×1e-3", 1e3),
    ("is", "IS", 1.0),
)
STAGE_ORDER = tuple(STAGE_NAMES)  # the last finished stage of a job is its row


def _job_number(path: Path) -> tuple[int, str]:
    m = re.match(r"(\d+)_?", path.name)
    return (int(m.group(1)) if m else 1 << 30, path.name)


def find_jobs(sweep_dir: str | Path) -> tuple[list[tuple[Path, Path]], list[Path]]:
    """The jobs of a multirun directory, by job number.

    Returns:
        ``(finished, unfinished)``: ``(job dir, run dir)`` of every job with a finished run
        (the run of its last finished stage), and the job directories without one.
    """
    sweep = Path(sweep_dir)
    if not sweep.is_dir():
        raise ConfigError(f"--sweep {sweep}: not a directory")
    finished, unfinished = [], []
    for job in sorted((p for p in sweep.iterdir() if p.is_dir()), key=_job_number):
        if (job / rundir.METRICS).is_file():
            finished.append((job, job))
            continue
        stages = [job / s for s in STAGE_ORDER if (job / s / rundir.METRICS).is_file()]
        others = sorted(p.parent for p in job.glob(f"*/{rundir.METRICS}") if p.parent not in stages)
        runs = stages + others
        if runs:
            finished.append((job, runs[-1]))
        elif (job / rundir.CONFIG).is_file() or any(job.glob(f"*/{rundir.CONFIG}")):
            unfinished.append(job)
    if not finished:
        raise ConfigError(
            f"--sweep {sweep}: no finished job (a job directory with metrics.json, or "
            "<job>/<stage>/metrics.json)"
        )
    return finished, unfinished


def _test_results(
    run: Path, summary: dict[str, Any]
) -> tuple[dict[str, Any] | None, paired.WindowValues | None]:
    """The job's test results and their per-window values (None where not kept): the
    run's own test (``metrics.json``, windows in ``<run>/test_windows.npz``, its ``cost`` and
    ``dataset`` beside ``test``), else ``python -m dpocc.evaluate``'s (``eval/test_metrics.json``,
    ``eval/test_windows.npz``). The results carry their ``cost`` where it was measured and their
    ``dataset`` where it was recorded (:mod:`dpocc.identity`)."""
    if summary.get("test"):
        test = {**summary["test"], "cost": summary.get("cost"), "dataset": summary.get("dataset")}
        return test, _windows(paired.windows_path(run), summary["test"], run)
    evaluated = rundir.eval_metrics(run, "test")
    if not evaluated.is_file():
        return None, None
    res = json.loads(evaluated.read_text())
    return res, _windows(paired.windows_path(evaluated.parent), res, evaluated)


def _windows(path: Path, res: dict[str, Any], source: Path) -> paired.WindowValues | None:
    if not path.is_file():
        return None
    windows = paired.load_windows(path)
    paired.check_results(windows, res, str(source))
    return windows


def _pm(metric: dict[str, Any] | None, scale: float) -> str:
    if not metric or metric.get("mean") is None:
        return ""
    return f"{metric['mean'] * scale:.2f} ± {(metric.get('se') or 0.0) * scale:.2f}"


def _baselines(runs: Sequence[Path], out: Path, names: Sequence[str]) -> list[dict[str, Any]]:
    """Score each baseline on the validation and test windows the runs used (their dataset,
    ``data.val_limit`` and ``extrap_start``); [] for runs of stage 1 (no recursion)."""
    from dpocc.evaluate import evaluate_baseline

    configs = [OmegaConf.load(r / rundir.CONFIG) for r in runs]
    roots = {str(c.data.root) for c in configs}
    extraps = {c.stage.extrap_start for c in configs}
    limits = {c.data.get("val_limit") for c in configs}
    if len(roots) > 1 or len(extraps) > 1 or len(limits) > 1:
        print("baselines left out: the jobs used different datasets, stages or val_limit")
        return []
    (extrap,) = extraps
    limited = [
        f"trainer.{k}={c.trainer[k]}"
        for c in configs
        for k in ("limit_val_batches", "limit_test_batches")
        if c.trainer.get(k) not in (None, 1.0)
    ]
    if limited:
        print(f"baselines left out: the jobs scored part of the windows ({limited[0]})")
        return []
    if extrap is None:
        print("baselines left out: the jobs' last stage predicts one step (stage 1)")
        return []
    (root,), (limit,) = roots, limits
    rows = []
    for name in names:
        row = {"name": name}
        for split in ("val", "test"):
            res = evaluate_baseline(
                name,
                root,
                out / "baselines" / name,
                split=split,
                extrap_start=int(extrap),
                limit=None if split == "test" else limit,
            )
            row[split] = res
        rows.append(row)
    return rows


def _numeric(values: Sequence[str]) -> list[float] | None:
    try:
        return [float(v) for v in values]
    except ValueError:
        return None


def sweep_report(
    sweep_dir: str | Path,
    out_dir: str | Path,
    *,
    baselines: Sequence[str] | None = None,
) -> dict[str, Any]:
    """Write ``sweep.md``, ``sweep.csv`` and ``sweep.png`` for a multirun directory (module
    docstring); return the rows (``job``, ``overrides``, ``summary``, ``test``) and paths.
    ``baselines``: the baseline keys scored beside the jobs (default: every baseline of
    :mod:`dpocc.predictors`)."""
    from dpocc.baselines import DISPLAY_NAMES as BASELINE_NAMES
    from dpocc.predictors import baseline_keys
    from dpocc.viz import DISPLAY_NAMES

    baselines = baseline_keys() if baselines is None else baselines

    out = Path(out_dir)
    finished, unfinished = find_jobs(sweep_dir)
    for job in unfinished:
        print(f"left out (no finished run): {job}")
    rows = []
    for job, run in finished:
        summary = json.loads((run / rundir.METRICS).read_text())
        name = DISPLAY_NAMES.get(summary.get("model"), summary.get("model", "?"))
        rows.append(
            {
                "job": job.name.split("_", 1)[0],
                "run_dir": str(run),
                "description": describe_run(run, name),
                "summary": summary,
                "val": summary.get("val_best") or summary.get("val"),
            }
        )
        rows[-1]["test"], rows[-1]["windows"] = _test_results(run, summary)
    identity.check_one_dataset([_checked(r) for r in rows])
    out.mkdir(parents=True, exist_ok=True)
    keys = varying_keys([r["description"] for r in rows])
    base_rows = _baselines([Path(r["run_dir"]) for r in rows], out, baselines)
    comparison = _compare(rows, base_rows, out)
    shown = bool(comparison.windows)  # no row with per-window values: no Δ columns

    costs = [(r["test"] or {}).get("cost") for r in rows] + [
        b["test"].get("cost") for b in base_rows
    ]
    marks = machine_marks(costs)
    head = ["job", *keys, "model", "stage", "params", *COST_HEAD, "epochs"]
    for split in ("val", "test"):
        head += [f"{split} {title}" for _, title, _ in SWEEP_METRICS]
    for _, title, _ in SWEEP_METRICS if shown else ():
        name, _, unit = title.partition(" ×")
        unit = f" ×{unit}" if unit else ""
        head += [f"Δ test {name} vs ref{unit}", f"Δ test {name} vs best baseline{unit}"]
    md = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    csv_head = ["job", *keys, "model", "stage", "parameters", *COST_CSV_HEAD, "epochs"]
    for split in ("val", "test"):
        for metric, _, _ in SWEEP_METRICS:
            csv_head += [f"{split}_{metric}", f"{split}_{metric}_se", f"{split}_{metric}_window_se"]
    csv_head += ["test_reference", "test_seeds"]
    for metric, _, _ in SWEEP_METRICS:
        for other in ("ref", "baseline"):
            csv_head += [f"test_{metric}_diff_{other}{s}" for s in ("", "_se", "_resolved")]
        csv_head.append(f"test_{metric}_best_baseline")
    csv_rows = []
    for i, r in enumerate(rows):
        s, d = r["summary"], r["description"]
        values = [d.overrides.get(k, "") for k in keys]
        cells = [r["job"], *values, d.name, STAGE_NAMES.get(d.stage or "", d.stage or "")]
        cells += [format_parameters(s.get("parameters")), *cost_cells(costs[i], marks)]
        cells.append(str(s.get("epochs", "")))
        line = [r["job"], *values, d.name, d.stage or "", s.get("parameters")]
        line += [*cost_csv(costs[i]), s.get("epochs")]
        for split in ("val", "test"):
            for metric, _, scale in SWEEP_METRICS:
                res = (r[split] or {}).get(metric)
                cells.append(_pm(res, scale))
                line += [(res or {}).get(k) for k in ("mean", "se", "window_se")]
        _paired_cells(comparison, i, cells, line, shown)
        md.append("| " + " | ".join(map(str, cells)) + " |")
        csv_rows.append(line)
    for i, b in enumerate(base_rows, start=len(rows)):
        cells = ["", *([""] * len(keys)), BASELINE_NAMES[b["name"]], "", "0"]
        cells += [*cost_cells(costs[i], marks), ""]
        line = ["", *([""] * len(keys)), b["name"], "", 0, *cost_csv(costs[i]), ""]
        for split in ("val", "test"):
            for metric, _, scale in SWEEP_METRICS:
                res = b[split][metric]
                cells.append(_pm(res, scale))
                line += [res["mean"], res["se"], res["window_se"]]
        _paired_cells(comparison, i, cells, line, shown)
        md.append("| " + " | ".join(cells) + " |")
        csv_rows.append(line)
    titles = {m: title for m, title, _ in SWEEP_METRICS}
    notes = paired.notes(comparison, titles)
    labels = [f"job {r['job']}" for r in rows] + [BASELINE_NAMES[b["name"]] for b in base_rows]
    notes.append(cost_note(costs, labels))
    text = "\n".join(md) + "\n" + "".join(f"\n{note}\n" for note in notes)
    write_text(out / "sweep.md", text)
    with atomic_write(out / "sweep.csv", "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(csv_head)
        writer.writerows(csv_rows)
    _plot(rows, keys, base_rows, out / "sweep.png")
    return {
        "rows": rows,
        "keys": keys,
        "baselines": base_rows,
        "table": str(out / "sweep.md"),
        "plot": str(out / "sweep.png"),
    }


def _checked(row: dict[str, Any]) -> dict[str, Any]:
    """A job's ``label``, test ``dataset`` and ``windows``, for
    :func:`dpocc.identity.check_one_dataset`."""
    windows = row["windows"]
    found = identity.identity_of(row["test"]) or identity.identity_of(
        windows.meta if windows is not None else None
    )
    return {"label": f"job {row['job']}", "dataset": found, "windows": windows}


def _compare(
    rows: list[dict[str, Any]], base_rows: list[dict[str, Any]], out: Path
) -> paired.Comparison:
    """The paired test differences of the jobs and baselines (:func:`dpocc.paired.compare`):
    a job is named ``job N``, its configuration its overrides without the seed. Jobs and
    baselines scored on different datasets or windows are refused
    (:func:`dpocc.identity.check_one_dataset`)."""
    from dpocc.baselines import DISPLAY_NAMES as BASELINE_NAMES

    table = []
    for r in rows:
        d = r["description"]
        test = r["test"] or {}
        table.append(
            {
                **{m: test.get(m) or {} for m, _, _ in SWEEP_METRICS},
                "label": f"job {r['job']}",
                "model": r["summary"].get("model"),
                "baseline": False,
                "group": paired.config_key(d.name, d.stage, d.overrides),
                "windows": r["windows"],
                "dataset": _checked(r)["dataset"],
            }
        )
    for b in base_rows:
        path = paired.windows_path(out / "baselines" / b["name"], "test")
        table.append(
            {
                **{m: b["test"][m] for m, _, _ in SWEEP_METRICS},
                "label": BASELINE_NAMES[b["name"]],
                "model": b["name"],
                "baseline": True,
                "group": ("baseline", b["name"]),
                "windows": _windows(path, b["test"], path) if path.is_file() else None,
                "dataset": identity.identity_of(b["test"]),
            }
        )
    identity.check_one_dataset(table, warn=False)
    return paired.compare(table, [m for m, _, _ in SWEEP_METRICS])


def _paired_cells(
    comparison: paired.Comparison, i: int, cells: list[str], line: list[Any], shown: bool
) -> None:
    """Append row ``i``'s paired differences to its Markdown cells (when ``shown``) and CSV."""
    line += [comparison.reference or "", comparison.seeds[i]]
    for metric, _, scale in SWEEP_METRICS:
        to_ref, to_base = comparison.to_reference[i][metric], comparison.to_baseline[i][metric]
        if shown:
            cells += [
                paired.format_difference(to_ref, scale),
                paired.format_difference(to_base, scale),
            ]
        line += [*paired.csv_difference(to_ref, 1.0), *paired.csv_difference(to_base, 1.0)]
        line.append(comparison.best_baseline[metric] or "")


def _plot(
    rows: list[dict[str, Any]], keys: list[str], base_rows: list[dict[str, Any]], path: Path
) -> None:
    from dpocc.baselines import DISPLAY_NAMES as BASELINE_NAMES
    from dpocc.viz import BASELINE_STYLE

    # x: the one swept key, or the first numeric one of several; one line per value of the others
    xkey = keys[0] if len(keys) == 1 else None
    if len(keys) > 1:
        xkey = next(
            (k for k in keys if _numeric([r["description"].overrides.get(k, "") for r in rows])),
            None,
        )
    if xkey is not None:
        labels = [r["description"].overrides.get(xkey, "") for r in rows]
        xlabel = xkey
    else:
        labels = [r["job"] for r in rows]
        xlabel = "job" + (f" ({', '.join(keys)})" if keys else "")
    others = [k for k in keys if k != xkey] if xkey is not None else []
    series: dict[str, list[int]] = {}
    for i, r in enumerate(rows):
        name = ", ".join(f"{k}={r['description'].overrides.get(k, '')}" for k in others)
        series.setdefault(name, []).append(i)
    numeric = _numeric(labels)
    xs = numeric if numeric is not None else list(range(len(rows)))
    logx = numeric is not None and min(xs) > 0 and max(xs) / min(xs) >= 10
    fig, axes = plt.subplots(1, len(SWEEP_METRICS), figsize=(14.5, 3.8), layout="constrained")
    for ax, (metric, title, scale) in zip(axes, SWEEP_METRICS, strict=True):
        values = []
        for k, (name, members) in enumerate(series.items()):
            for split, marker, offset in (("val", "o", -0.03), ("test", "s", 0.03)):
                pts = [(xs[i], rows[i][split][metric]) for i in members if rows[i][split]]
                if not pts:
                    continue
                pts.sort(key=lambda p: p[0])
                # validation and test side by side: a small shift (multiplicative on a log axis)
                shifted = [x * (1 + offset) if logx else x + offset * 4 for x, _ in pts]
                values += [m["mean"] * scale for _, m in pts]
                ax.errorbar(
                    shifted,
                    [m["mean"] * scale for _, m in pts],
                    yerr=[(m.get("se") or 0.0) * scale for _, m in pts],
                    marker=marker,
                    ls=("-" if split == "test" else "--") if numeric is not None else "none",
                    color=f"C{k}",
                    alpha=1.0 if split == "test" else 0.6,
                    capsize=3,
                    label=f"{name}: {split}" if name else split,
                )
        for b in base_rows:
            style = BASELINE_STYLE.get(b["name"], {"color": "0.5"})
            values.append(b["test"][metric]["mean"] * scale)
            ax.axhline(
                b["test"][metric]["mean"] * scale,
                ls="--",
                lw=1.2,
                color=style["color"],
                label=f"{BASELINE_NAMES[b['name']]} (test)",
            )
        if logx:
            ax.set_xscale("log")
        if numeric is None or logx:
            ax.set_xticks(xs, labels)
        ax.set_xlabel(xlabel)
        ax.set_title(title)
        ax.grid(alpha=0.3)
        spread = [v for v in values if v > 0]
        if metric != "dynamic_mse" and spread and max(spread) / min(spread) >= 10:
            ax.set_yscale("log")  # the vacuous rows sit far above the rest (as in Figure 4)
            ax.yaxis.set_major_formatter(ScalarFormatter())
            ax.yaxis.set_minor_formatter(NullFormatter())
    handles, names = axes[0].get_legend_handles_labels()
    fig.legend(handles, names, loc="outside right upper", fontsize=8, frameon=False)
    save_figure(fig, path, dpi=130)
    plt.close(fig)
