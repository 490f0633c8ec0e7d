"""Evaluation of trained runs, the paper's table and figures, and the resumable pipeline."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf
from test_train import SMALL, compose_train
from toydata import make_toy_dataset

from dpocc import evidential, paired
from dpocc.cost import count_flops, cpu_name
from dpocc.evaluate import evaluate_baseline, evaluate_run
from dpocc.evaluate import main as evaluate_main
from dpocc.forecaster import OccupancyForecaster
from dpocc.identity import dataset_identity, describe
from dpocc.metrics import METRIC_NAMES
from dpocc.pipeline import Pipeline
from dpocc.report import (
    PAPER_TABLE,
    build_report,
    figure4,
    load_results,
    reliability_figure,
    table1,
    table2,
)
from dpocc.report import main as report_main
from dpocc.shards import ShardDataset
from dpocc.train import train

STAGE2 = ["stage=recursive", "stage.sequence_length=8", "stage.extrap_start=5"]


@pytest.fixture(scope="module")
def trained_runs(toy_dataset, tmp_path_factory):
    """Stage-2 runs of a small PredNet and double prong on the toy data (5 inputs, 3 predicted)."""
    runs = {}
    for model in ("prednet", "double_prong"):
        run = tmp_path_factory.mktemp(f"run_{model}")
        cfg = compose_train(
            [
                f"model={model}",
                *SMALL[model],
                "debug=fast",
                "~callbacks.progress",
                *STAGE2,
                "trainer.limit_test_batches=1.0",
                f"data.root={toy_dataset}",
                f"run_dir={run}",
            ]
        )
        train(cfg)
        runs[model] = run
    return runs


def test_evaluation_equals_the_runs_own_test_step(trained_runs):
    for run in trained_runs.values():
        trained = json.loads((run / "metrics.json").read_text())["test"]
        evaluated = evaluate_run(run, checkpoint="best", accelerator="cpu")
        for name in METRIC_NAMES:
            assert evaluated[name]["mean"] == pytest.approx(trained[name]["mean"], rel=1e-6)
            assert evaluated[name]["per_step"] == pytest.approx(trained[name]["per_step"], rel=1e-6)
        assert len(evaluated["mse"]["per_step"]) == 3  # frames 5, 6, 7 of 8
        # the same cost measured by the run's own test and by the evaluation
        cost, own = evaluated["cost"], json.loads((run / "metrics.json").read_text())["cost"]
        assert cost["flops_per_window"] == own["flops_per_window"] > 0
        assert cost["parameters"] == evaluated["parameters"] == own["parameters"]
        assert (run / "eval" / "test_metrics.csv").read_text().count("\n") == 3 + 2
        # every window's values, with its identity, beside the JSON
        windows = paired.load_windows(run / "eval" / "test_windows.npz")
        ds = ShardDataset(OmegaConf.load(run / "config.yaml").data.root, "test")
        assert windows.identities() == [(str(s), int(t)) for s, t in ds.windows]
        assert set(windows.values) == set(METRIC_NAMES)
        assert all(v.shape == (len(ds), 3) for v in windows.values.values())
        paired.check_results(windows, evaluated, "the evaluation")
        # the run's own test after training kept them too, beside metrics.json
        own = paired.load_windows(run / "test_windows.npz")
        paired.check_results(own, trained, "metrics.json")
        assert own.identities() == windows.identities()
        for name in METRIC_NAMES:
            np.testing.assert_allclose(own.values[name], windows.values[name], rtol=1e-6)


def test_double_prong_metrics_use_the_renormalized_fusion(trained_runs, toy_dataset):
    run = trained_runs["double_prong"]
    module = OccupancyForecaster.load_from_checkpoint(
        run / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False
    )
    with torch.no_grad():  # make both prongs confident so that their fusion conflicts
        module.net.dynamic_prong.ahat[0].bias.copy_(torch.tensor([0.6, 0.0]))
        module.net.static_prong.ahat[0].bias.add_(torch.tensor([0.0, 0.5]))
    item = ShardDataset(toy_dataset, "test")[0]
    batch = {"masses": item["masses"][None], "mask": item["mask"][None]}
    with torch.no_grad():
        evaluated = module.predict_masses(batch)
        raw = module.net(batch["masses"], batch["mask"], extrap_start=5)
    expected = evidential.renormalize(raw.masses, raw.conflict)[:, 5:]
    assert torch.allclose(evaluated, expected, atol=1e-6)
    dempster = evidential.combine(raw.static, raw.dynamic, normalize=True)[:, 5:]
    assert torch.allclose(evaluated, dempster, atol=1e-5)
    assert raw.conflict[:, 5:].max() > 0  # renormalization changed something: the test can fail
    assert not torch.allclose(evaluated, raw.masses[:, 5:], atol=1e-6)


def md_of(out: Path) -> str:
    return (out / "table1.md").read_text()


def _table_lines(md: str) -> list[str]:
    """The lines of the table of a ``table1.md``, without its footnotes."""
    return md.strip().split("\n\n")[0].splitlines()


def _fake_run(root: Path, model: str, params: int, scale: float, baseline: bool = False) -> Path:
    run = root / model
    (run / "eval").mkdir(parents=True)
    per = [scale * (1 + 0.1 * k) for k in range(15)]
    res = {"model": model, "parameters": params, "extrap_start": 5, "step_seconds": 0.1}
    for name, factor in (
        ("mse", 1e-2),
        ("dynamic_mse", 1e-3),
        ("dynamic_cell_mse", 1e-1),
        ("is", 1.0),
    ):
        vals = [v * factor for v in per]
        mean = sum(vals) / len(vals)
        res[name] = {
            "mean": mean,
            "se": 0.01 * mean,
            "per_step": vals,
            "per_step_se": [0.05 * v for v in vals],
            "count": [10] * 15,
        }
    if baseline:  # the layout of python -m dpocc.evaluate --baseline ... --out DIR
        res["checkpoint"] = None
        (run / "eval").rmdir()
        (run / "test_metrics.json").write_text(json.dumps(res))
    else:
        (run / "eval" / "test_metrics.json").write_text(json.dumps(res))
    return run


def test_table_and_curves_from_fake_runs(tmp_path):
    runs = [
        _fake_run(tmp_path, "PredNet", 1_232_158, 3.5),
        _fake_run(tmp_path, "DoubleProng", 1_878_716, 3.0),
    ]
    results = load_results(runs)
    assert [r["label"] for r in results] == ["Double-prong", "PredNet"]  # the paper's order
    md = table1(results, tmp_path)
    lines = _table_lines(md)
    assert len(lines) == 4
    # results without per-window values: no paired columns, and a footnote says why
    assert "Δ" not in lines[0] and "No Δ for any row: no per-window values" in md
    # mean of 3.0 * (1 + 0.1 k), k < 15, is 3.0 * 1.7 = 5.1 (x1e-2 for MSE), SE 1 % of it
    # parameters exact; no cost measured for these results: empty cells, and a footnote says so
    # the lowest value of each metric in bold (the double prong's 5.10 against PredNet's 5.95)
    assert (
        "| Double-prong | 1,878,716 |  |  | **5.10 ± 0.05** | **5.10 ± 0.05** | **5.10 ± 0.05** |"
        in lines[2]
    )
    assert "| 5.95 ± 0.06 | 5.95 ± 0.06 | 5.95 ± 0.06 |" in lines[3] and "↓" in lines[0]
    assert "No cost for Double-prong, PredNet: evaluated before" in md
    assert f"{PAPER_TABLE['DoubleProng'][1]:.2f}" in lines[2]
    csv_rows = (tmp_path / "table1.csv").read_text().strip().splitlines()
    assert len(csv_rows) == 3 and csv_rows[0].startswith(
        "model,parameters,flops_per_window,windows_per_second,cost_device,cost_machine,"
        "cost_threads,cost_batch_size,mse_x1e-2"
    )
    figure4(results, tmp_path / "figure4.png")
    assert (tmp_path / "figure4.png").stat().st_size > 10_000


def test_table_and_curves_with_baseline_rows(tmp_path):
    runs = [_fake_run(tmp_path, "DoubleProng", 1_878_716, 3.0)]
    bases = [
        _fake_run(tmp_path, name, 0, scale, baseline=True)
        for name, scale in (("vacuous", 9.0), ("persistence", 4.0), ("ego_persistence", 3.5))
    ]
    results = load_results(runs, baselines=bases)
    labels = [r["label"] for r in results]
    assert labels == ["Double-prong", "Persistence", "Ego persistence", "Vacuous"]
    assert [r["baseline"] for r in results] == [False, True, True, True]
    # A baseline directory among the runs is recognised by its layout.
    assert [r["label"] for r in load_results([*runs, bases[1]])] == ["Double-prong", "Persistence"]
    lines = _table_lines(table1(results, tmp_path))
    assert len(lines) == 2 + 4
    # mean of 4.0 * (1 + 0.1 k) over 15 steps is 4.0 * 1.7 = 6.8; no paper values.
    assert lines[3] == (
        "| Persistence | 0 |  |  | 6.80 ± 0.07 | 6.80 ± 0.07 | 6.80 ± 0.07 |  |  |  |"
    )
    assert lines[5].startswith("| Vacuous | 0 |  |  | 15.30 ± 0.15 |")
    with (tmp_path / "table1.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [r["model"] for r in rows] == labels
    ego = rows[2]
    assert ego["parameters"] == "0" and ego["paper_mse_x1e-2"] == ""
    assert ego["mse_window_se_x1e-2"] == ""  # these results lack the sampling error
    assert float(ego["mse_x1e-2"]) == pytest.approx(3.5 * 1.7)
    fig = figure4(results, tmp_path / "figure4.png")
    lines2d = fig.axes[0].get_lines()
    assert [ln.get_label() for ln in lines2d] == labels
    assert lines2d[0].get_linestyle() == "-"
    assert all(ln.get_linestyle() == "--" for ln in lines2d[1:])  # baselines dashed
    from matplotlib.colors import to_rgb

    for ln in lines2d[1:]:
        r, g, b = to_rgb(ln.get_color())
        assert r == g == b  # grey
    with pytest.raises(FileNotFoundError, match="score the baseline first"):
        load_results([], baselines=[tmp_path / "nothing"])
    with pytest.raises(ValueError, match="not a baseline"):
        load_results([], baselines=[_fake_run(tmp_path, "MIM", 10, 1.0, baseline=True)])


def test_baseline_evaluation_cli_writes_a_runs_keys(trained_runs, toy_dataset, tmp_path, capsys):
    run_res = evaluate_run(trained_runs["prednet"], accelerator="cpu")
    run_csv = (trained_runs["prednet"] / "eval" / "test_metrics.csv").read_text().splitlines()
    out = tmp_path / "persistence"
    evaluate_main(["--baseline", "persistence", "--data", str(toy_dataset), "--out", str(out)])
    assert "persistence: mse=" in capsys.readouterr().out
    res = json.loads((out / "test_metrics.json").read_text())
    assert set(res) == set(run_res)
    for name in METRIC_NAMES:
        assert set(res[name]) == set(run_res[name])
        assert len(res[name]["per_step"]) == 3  # frames 5, 6, 7 of 8, as the network's
    assert res["model"] == "persistence" and res["parameters"] == 0 and res["checkpoint"] is None
    assert res["extrap_start"] == 5 and res["split"] == "test"
    cost = run_res["cost"]  # the network's cost, measured on the windows it scored
    assert cost["parameters"] == run_res["parameters"] and cost["device"] == "cpu"
    assert cost["machine"] == cpu_name() and cost["threads"] == torch.get_num_threads()
    assert cost["windows"] == len(ShardDataset(toy_dataset, "test")) and cost["forward_seconds"] > 0
    assert cost["windows_per_second"] == pytest.approx(cost["windows"] / cost["forward_seconds"])
    assert cost["torch"] == torch.__version__
    module = OccupancyForecaster.load_from_checkpoint(
        run_res["checkpoint"], map_location="cpu", weights_only=False
    )
    module.configure_evaluation(5)
    item = ShardDataset(toy_dataset, "test")[0]  # one window, evaluated recursively from 5 inputs
    assert cost["flops_per_window"] == count_flops(module, item["masses"][None], item["mask"][None])
    assert res["cost"]["flops_per_window"] == 0 and res["cost"]["windows_per_second"] > 0
    base_csv = (out / "test_metrics.csv").read_text().splitlines()
    assert base_csv[0] == run_csv[0] and len(base_csv) == len(run_csv) == 3 + 2
    # The same windows as the networks: a direct computation of the per-step MSE of p(O).
    ds = ShardDataset(toy_dataset, "test")
    assert res["mse"]["count"] == run_res["mse"]["count"] == [len(ds)] * 3
    errors = np.zeros((len(ds), 3))
    for i in range(len(ds)):
        p = evidential.pignistic(ds[i]["masses"]).numpy().astype(np.float64)
        errors[i] = ((p[5:] - p[4]) ** 2).mean(axis=(1, 2))
    assert res["mse"]["per_step"] == pytest.approx(errors.mean(axis=0).tolist(), rel=1e-5)
    windows = paired.load_windows(out / "test_windows.npz")  # each window at each step
    assert windows.identities() == [(str(s), int(t)) for s, t in ds.windows]
    np.testing.assert_allclose(windows.values["mse"], errors, rtol=1e-5)
    assert windows.meta["model"] == "persistence" and windows.meta["extrap_start"] == 5
    assert res["mse"]["per_step"][2] > 0  # the scene moves: the test can fail
    # The toy ego stands still, so moving the last frame by its motion changes nothing.
    ego = evaluate_baseline("ego_persistence", toy_dataset, tmp_path / "ego")
    for name in METRIC_NAMES:
        assert ego[name]["per_step"] == pytest.approx(res[name]["per_step"], abs=1e-7)
    vac = evaluate_baseline("vacuous", toy_dataset, tmp_path / "vacuous", batch_size=1)
    assert vac["mse"]["mean"] > res["mse"]["mean"]


def test_baseline_cli_refuses_bad_arguments(toy_dataset, tmp_path, capsys):
    for argv, msg in (
        (["--baseline", "persistence", "--out", str(tmp_path)], "needs --data"),
        (["--baseline", "persistence", "--data", str(toy_dataset)], "needs --data"),
        ([str(tmp_path), "--baseline", "vacuous", "--data", "x", "--out", "y"], "not both"),
        ([], "give training run directories"),
    ):
        with pytest.raises(SystemExit):
            evaluate_main(argv)
        assert msg in capsys.readouterr().err


def test_missing_evaluation_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="evaluate the run first"):
        load_results([tmp_path])


def _one_line_error(capsys, main, argv: list[str]) -> str:
    with pytest.raises(SystemExit) as stop:
        main(argv)
    assert stop.value.code == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def test_results_record_their_dataset_and_another_dataset_keeps_its_own(
    trained_runs, toy_dataset, tmp_path, capsys
):
    """``evaluate RUN --data-root OTHER`` once replaced ``RUN/eval/test_metrics.json`` by
    results on another dataset that did not say so, and the report put them beside baselines
    scored on the first: every result now records its dataset, and neither happens."""
    run = trained_runs["prednet"]
    other = make_toy_dataset(tmp_path / "other", seed=1)  # the same windows, other data
    ours, theirs = dataset_identity(toy_dataset), dataset_identity(other)
    assert ours["config_hash"] != theirs["config_hash"]
    assert ours == {
        "root": str(toy_dataset.absolute()),
        "config_hash": json.loads((toy_dataset / "manifest.json").read_text())["config_hash"],
        "grid": {"height": 16, "width": 16, "resolution": 1 / 3},
    }
    # every result written records it: the run's own test, evaluations and baselines
    assert json.loads((run / "metrics.json").read_text())["dataset"] == ours
    assert paired.load_windows(run / "test_windows.npz").meta["dataset"] == ours
    evaluate_main([str(run), "--accelerator", "cpu"])
    kept = (run / "eval" / "test_metrics.json").read_bytes()
    assert json.loads(kept)["dataset"] == ours
    assert paired.load_windows(run / "eval" / "test_windows.npz").meta["dataset"] == ours
    capsys.readouterr()
    # another dataset into the same directory: refused before evaluating, the result kept
    line = _one_line_error(
        capsys, evaluate_main, [str(run), "--data-root", str(other), "--accelerator", "cpu"]
    )
    assert line == (
        f"dpocc.evaluate: error: {run / 'eval' / 'test_metrics.json'} holds results on another "
        f"dataset, {describe(ours)}; this evaluation is on {describe(theirs)}; pass "
        "--out <another dir> to keep both"
    )
    assert (run / "eval" / "test_metrics.json").read_bytes() == kept
    # --out keeps both
    out = tmp_path / "on_other"
    evaluate_main([str(run), "--data-root", str(other), "--out", str(out), "--accelerator", "cpu"])
    assert json.loads((out / "test_metrics.json").read_text())["dataset"] == theirs
    assert f"-> {out}" in capsys.readouterr().out
    # the same dataset again replaces the result
    evaluate_run(run, accelerator="cpu", out_dir=out, data_root=str(other))
    assert json.loads((out / "test_metrics.json").read_text())["cost"] != json.loads(kept)["cost"]
    with pytest.raises(SystemExit):
        evaluate_main([str(run), str(run), "--out", str(tmp_path / "both")])
    assert "--out takes one run directory" in capsys.readouterr().err
    # baselines alike
    base = tmp_path / "persistence"
    evaluate_baseline("persistence", other, base)
    assert json.loads((base / "test_metrics.json").read_text())["dataset"] == theirs
    assert paired.load_windows(base / "test_windows.npz").meta["dataset"] == theirs
    argv = ["--baseline", "persistence", "--data", str(toy_dataset), "--out", str(base)]
    line = _one_line_error(capsys, evaluate_main, argv)
    assert line.startswith(f"dpocc.evaluate: error: {base / 'test_metrics.json'} holds results ")
    assert describe(theirs) in line and "pass --out <another dir>" in line
    # the report refuses the network on one dataset beside the baseline of the other
    report = tmp_path / "report"
    line = _one_line_error(
        capsys, report_main, [str(run), "--baselines", str(base), "--out", str(report)]
    )
    assert line == (
        f"dpocc.report: error: PredNet, stage 2 and Persistence were scored on different "
        f"datasets: PredNet, stage 2 on {describe(ours)}, Persistence on {describe(theirs)}; "
        "report each dataset's results in a table of its own"
    )
    assert not report.exists()  # a failed report leaves no empty folder
    # the network's results on the other dataset, in a directory of their own, go with it
    rows = load_results([out], baselines=[base])
    assert [(r["label"], r["run_dir"]) for r in rows] == [
        ("PredNet, stage 2", str(run)),
        ("Persistence", str(base)),
    ]


def test_report_refuses_rows_on_different_windows_and_warns_of_unknown_datasets(
    toy_dataset, tmp_path, capsys
):
    full, part = tmp_path / "full", tmp_path / "part"
    evaluate_baseline("persistence", toy_dataset, full)
    evaluate_baseline("vacuous", toy_dataset, part, limit=2)  # the first 2 test windows
    n = len(ShardDataset(toy_dataset, "test"))
    assert n > 2
    with pytest.raises(ValueError) as err:
        load_results([], baselines=[full, part])
    ds = describe(json.loads((full / "test_metrics.json").read_text())["dataset"])
    assert str(err.value).startswith(
        f"Persistence and Vacuous were scored on different windows ({n} and 2; "
    )
    assert str(err.value).endswith(
        f"Persistence on {ds}, Vacuous on {ds}; score both on the same dataset and split"
    )
    # results without a dataset (written before dpocc recorded it) are accepted, with a warning
    old = _fake_run(tmp_path, "PredNet", 1_232_158, 3.5)
    capsys.readouterr()
    rows = load_results([old], baselines=[full])
    assert [r["dataset"] is None for r in rows] == [True, False]
    assert capsys.readouterr().err.strip().splitlines() == [
        "dpocc.report: warning: PredNet: the dataset of these results is unknown (written "
        "before dpocc recorded it) and was not checked; evaluate them again to record it"
    ]
    # a report of such baselines alone needs the dataset named; one that records it does not
    written = build_report([], tmp_path / "r1", baselines=[full])
    assert written["rows"] == ["Persistence"] and Path(written["figure3"][0]).is_file()
    res = json.loads((full / "test_metrics.json").read_text())
    del res["dataset"]
    (full / "test_metrics.json").write_text(json.dumps(res))
    (full / "test_windows.npz").unlink()
    with pytest.raises(ValueError, match="needs --data-root"):
        build_report([], tmp_path / "r2", baselines=[full])
    written = build_report([], tmp_path / "r2", baselines=[full], data_root=str(toy_dataset))
    assert written["rows"] == ["Persistence"]


@pytest.mark.slow  # the report with baselines below covers the default suite
def test_full_report_from_trained_runs(trained_runs, tmp_path):
    for run in trained_runs.values():
        evaluate_run(run, accelerator="cpu")
    written = build_report(list(trained_runs.values()), tmp_path / "report", sequences=[0, 1])
    for key, least in (("table", 200), ("figure4", 10_000), ("gif", 1000)):
        assert Path(written[key]).stat().st_size > least
    assert len(written["figure3"]) == 2
    assert all(Path(p).stat().st_size > 10_000 for p in written["figure3"])
    assert list((tmp_path / "report" / "tb").glob("events.out.tfevents.*"))
    table = (tmp_path / "report" / "table1.md").read_text()
    assert "Double-prong" in table and "PredNet" in table
    assert Path(written["curves"]).stat().st_size > 10_000


def test_full_report_with_baselines(trained_runs, toy_dataset, tmp_path):
    prednet = trained_runs["prednet"]
    evaluate_run(prednet, accelerator="cpu")
    bases = []
    for name in ("persistence", "ego_persistence", "vacuous", "constant_velocity"):
        evaluate_baseline(name, toy_dataset, tmp_path / "baselines" / name)
        bases.append(tmp_path / "baselines" / name)
    out = tmp_path / "report"
    report_main([str(prednet), "--baselines", *map(str, bases), "--out", str(out)])
    table = _table_lines((out / "table1.md").read_text())
    assert [line.split(" | ")[0] for line in table[2:]] == [
        "| PredNet, stage 2",  # the run's training stage is part of its label
        "| Persistence",
        "| Ego persistence",
        "| Vacuous",
        "| Constant velocity",
    ]
    assert all(line.split(" | ")[1] == "0" for line in table[3:])
    # the cost columns: measured for every row, on this machine, named in the footnote
    assert table[0].startswith("| model | params | GFLOP/window | windows/s | MSE")
    assert all(float(line.split(" | ")[3].replace(",", "")) > 0 for line in table[2:])
    assert float(table[2].split(" | ")[2]) > 0 and table[3].split(" | ")[2] == "0"
    assert f"on {cpu_name()} (cpu, {torch.get_num_threads()} thread" in md_of(out)
    # every row has per-window values: paired columns, no row without them
    md = (out / "table1.md").read_text()
    assert "Δ MSE vs best baseline ×1e-2" in table[0] and "No Δ" not in md
    assert "reference row, PredNet, stage 2" in md  # no double prong: the first network
    written = build_report([prednet], tmp_path / "r2", baselines=bases, sequences=[1])
    assert written["rows"] == [
        "PredNet, stage 2",
        "Persistence",
        "Ego persistence",
        "Vacuous",
        "Constant velocity",
    ]
    assert Path(written["figure3"][0]).stat().st_size > 10_000
    # Only baselines: the dataset they recorded (see below for those that record none)
    only = build_report([], tmp_path / "r3", baselines=bases)
    assert only["rows"] == ["Persistence", "Ego persistence", "Vacuous", "Constant velocity"]


@pytest.mark.slow
def test_pipeline_runs_and_resumes(toy_dataset, tmp_path):
    preset = tmp_path / "tiny.yaml"
    OmegaConf.save(
        {
            "name": "tiny",
            "out": str(tmp_path / "out"),
            "data_root": str(toy_dataset),
            "generate": [],
            "train": [
                *SMALL["prednet"],
                "debug=fast",
                "~callbacks.progress",
                "stage.sequence_length=8",
                "trainer.limit_test_batches=1.0",
            ],
            "models": ["prednet"],
            "baselines": ["persistence", "vacuous"],
            "report": {"sequences": [0]},
        },
        preset,
    )
    first = Pipeline(str(preset)).run()
    table = Path(first["report"]) / "table1.md"
    assert "PredNet" in table.read_text()
    assert "| Persistence | 0 |" in table.read_text() and "| Vacuous | 0 |" in table.read_text()
    scored = tmp_path / "out/baselines/persistence/test_metrics.json"
    stamp = (tmp_path / "out/runs/prednet/recursive/metrics.json").stat().st_mtime
    base_stamp = scored.stat().st_mtime
    Pipeline(str(preset)).run()  # everything is done already: nothing is retrained
    assert (tmp_path / "out/runs/prednet/recursive/metrics.json").stat().st_mtime == stamp
    assert scored.stat().st_mtime == base_stamp  # nor scored again


def _fake_stage_run(run: Path, stage: str, mse: list[float], init_from: Path | None) -> None:
    from torch.utils.tensorboard import SummaryWriter

    run.mkdir(parents=True)
    config = {"stage": {"name": stage}, "init_from": str(init_from) if init_from else None}
    OmegaConf.save(OmegaConf.create(config), run / "config.yaml")
    writer = SummaryWriter(str(run / "tb"))
    for k, value in enumerate(mse):
        step = 32 * (k + 1)
        writer.add_scalar("val/mse", value, step)
        writer.add_scalar("val/dynamic_mse", value / 10, step)
        writer.add_scalar("val/is", value * 100, step)
    writer.close()


def test_validation_curves_follow_init_from_to_the_stage_1_run(tmp_path):
    from dpocc.report import _stage_runs, figure_curves, validation_curves

    one, two = tmp_path / "net" / "one_step", tmp_path / "net" / "recursive"
    _fake_stage_run(one, "one_step", [0.03, 0.02, 0.025], None)
    # relative to where training ran (tmp_path, a folder above the runs), not to the cwd
    init = Path("net/one_step/checkpoints/best-epoch001.ckpt")
    _fake_stage_run(two, "recursive", [0.05, 0.04], init)
    assert _stage_runs(two) == [one, two]
    curves = validation_curves(one)
    assert curves["mse"]["steps"] == [32, 64, 96]
    assert curves["is"]["values"] == pytest.approx([3.0, 2.0, 2.5])
    result = {"run_dir": str(two), "label": "Double-prong, stage 2", "baseline": False}
    fig = figure_curves([result], tmp_path / "curves.png")
    axes = np.asarray(fig.axes[:6]).reshape(2, 3)
    assert [ax.get_title() for ax in axes[:, 0]] == [
        "validation MSE, stage 1",
        "validation MSE, stage 2",
    ]
    line, star = axes[0, 0].get_lines()
    assert list(line.get_ydata()) == pytest.approx([0.03, 0.02, 0.025])
    assert (list(star.get_xdata()), list(star.get_ydata())) == ([64], pytest.approx([0.02]))
    assert [t.get_text() for t in fig.legends[0].get_texts()] == ["Double-prong"]
    assert (tmp_path / "curves.png").stat().st_size > 10_000


def _with_occupancy_scores(run: Path, pred_p: float | None, baseline: bool = False) -> Path:
    """Add the occupancy scores of a scored toy batch to a :func:`_fake_run`'s JSON: the
    target has one occupied cell in four; the prediction is the target (``pred_p`` None) or
    the constant ``pred_p``."""
    from dpocc.metrics import metric_results, metric_set, score_batch

    t = torch.tensor([[0.9, 0.1], [0.1, 0.1]]).expand(2, 15, 2, 2)
    p = t if pred_p is None else torch.full_like(t, pred_p)
    metrics = metric_set(15)
    mask = torch.ones_like(t)
    score_batch(torch.stack([t, 1 - t], 2), mask, torch.stack([p, 1 - p], 2), metrics)
    path = run / "test_metrics.json" if baseline else run / "eval" / "test_metrics.json"
    res = json.loads(path.read_text())
    res.update({k: v for k, v in metric_results(metrics).items() if k not in res})
    path.write_text(json.dumps(res))
    return run


def test_table2_and_reliability_diagram(tmp_path):
    runs = [_with_occupancy_scores(_fake_run(tmp_path, "DoubleProng", 1_878_716, 3.0), None)]
    bases = [
        _with_occupancy_scores(_fake_run(tmp_path, "vacuous", 0, 9.0, baseline=True), 0.5, True),
        _fake_run(tmp_path, "persistence", 0, 4.0, baseline=True),  # written before the scores
    ]
    results = load_results(runs, baselines=bases)
    md = table2(results, tmp_path)
    lines = _table_lines(md)
    assert lines[0].startswith("| model | AP | AUC | soft IoU | ECE | AP dyn. |")
    assert lines[2] == "| better |" + " higher | higher | higher | lower |" * 2
    # p = the target's p (0.9, 0.1 x 3): ranked perfectly, soft IoU 0.9 / (0.9 + 0.3 + 0.1),
    # ECE (0.1 + 3 x 0.1) / 4; the vacuous p: AP = the positive rate 1/4, AUC 1/2, soft IoU
    # r / (1 + r) = 0.2, ECE |0.5 - 1/4| (one step's value on every step: SE 0)
    assert lines[3].startswith(
        "| Double-prong | 1.000 ± 0.000 | 1.000 ± 0.000 | 0.692 ± 0.000 | 0.100 ± 0.000 |"
    )
    assert (
        lines[5]
        == "| Vacuous | "
        + " | ".join(["0.250 ± 0.000", "0.500 ± 0.000", "0.200 ± 0.000", "0.250 ± 0.000"] * 2)
        + " |"
    )
    assert lines[4] == "| Persistence |" + "  |" * 8
    assert "No occupancy scores for Persistence" in md
    table1(results, tmp_path)
    with (tmp_path / "table1.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert float(rows[2]["ap"]) == pytest.approx(0.25) and rows[1]["ap"] == ""
    assert float(rows[2]["dynamic_ece_pooled"]) == pytest.approx(0.25)
    # Table I as it was, with the two cost columns: model, params, cost x 2, 3 metrics, 3 paper
    assert (tmp_path / "table1.md").read_text().splitlines()[0].count("|") == 11
    fig = reliability_figure(results, tmp_path / "reliability.png")
    assert len([ax for ax in fig.axes if ax.get_visible()]) == 2 * 2  # 2 rows, twin count axes
    assert (tmp_path / "reliability.png").stat().st_size > 10_000
