"""Evaluation of trained runs, the paper's table and figures, and the resumable pipeline."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf
from test_train import SMALL, compose_train

from dpocc import evidential
from dpocc.evaluate import evaluate_run
from dpocc.forecaster import METRIC_NAMES, OccupancyForecaster
from dpocc.pipeline import Pipeline
from dpocc.report import PAPER_TABLE, build_report, figure4, load_results, table1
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
        assert (run / "eval" / "test_metrics.csv").read_text().count("\n") == 3 + 2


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
        raw = module.net(batch["masses"], batch["mask"], extrap_start=5, normalize=False)
        normalized = module.net(batch["masses"], batch["mask"], extrap_start=5, normalize=True)
    expected = evidential.renormalize(raw.masses, raw.conflict)[:, 5:]
    assert torch.allclose(evaluated, expected, atol=1e-6)
    assert torch.allclose(evaluated, normalized.masses[:, 5:], atol=1e-5)
    assert raw.conflict[:, 5:].max() > 0  # renormalization changed something: the test can fail
    assert not torch.allclose(evaluated, raw.masses[:, 5:], atol=1e-6)


def _fake_run(root: Path, model: str, params: int, scale: float) -> Path:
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
    lines = md.strip().splitlines()
    assert len(lines) == 4
    # mean of 3.0 * (1 + 0.1 k), k < 15, is 3.0 * 1.7 = 5.1 (x1e-2 for MSE), SE 1 % of it
    assert "| Double-prong | 1.88M | 5.10 ± 0.05 | 5.10 ± 0.05 | 5.10 ± 0.05 |" in lines[2]
    assert f"{PAPER_TABLE['DoubleProng'][1]:.2f}" in lines[2]
    csv_rows = (tmp_path / "table1.csv").read_text().strip().splitlines()
    assert len(csv_rows) == 3 and csv_rows[0].startswith("model,parameters,mse_x1e-2")
    figure4(results, tmp_path / "figure4.png")
    assert (tmp_path / "figure4.png").stat().st_size > 10_000


def test_missing_evaluation_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="evaluate the run first"):
        load_results([tmp_path])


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
            "report": {"sequences": [0]},
        },
        preset,
    )
    first = Pipeline(str(preset)).run()
    table = Path(first["report"]) / "table1.md"
    assert "PredNet" in table.read_text()
    stamp = (tmp_path / "out/runs/prednet/recursive/metrics.json").stat().st_mtime
    Pipeline(str(preset)).run()  # everything is done already: nothing is retrained
    assert (tmp_path / "out/runs/prednet/recursive/metrics.json").stat().st_mtime == stamp
