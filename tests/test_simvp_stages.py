"""SimVP-gSTA and TAU through the whole chain: stage 1, stage 2 from it, evaluation, Table I."""

from __future__ import annotations

import json

import pytest
from test_train import FAST, compose_train

from dpocc.evaluate import evaluate_run
from dpocc.report import build_report, load_results
from dpocc.train import train


@pytest.fixture(scope="module")
def two_stage_runs(toy_dataset, tmp_path_factory):
    """Stage 1, then stage 2 from its last checkpoint, of each network at size=tiny."""
    runs = {}
    for model in ("simvp", "tau"):
        root = tmp_path_factory.mktemp(model)
        common = [f"model={model}", "size=tiny", *FAST, f"data.root={toy_dataset}"]
        s1 = train(compose_train([*common, f"run_dir={root / 's1'}"]))
        last = root / "s1" / s1["last_checkpoint"]
        stage2 = ["stage=recursive", "stage.sequence_length=8", f"init_from={last}"]
        s2 = train(compose_train([*common, *stage2, f"run_dir={root / 's2'}"]))
        runs[model] = (root / "s1", root / "s2", s1, s2)
    return runs


@pytest.mark.parametrize(("model", "name"), [("simvp", "SimVP"), ("tau", "TAU")])
def test_both_stages_train_and_evaluate(two_stage_runs, model, name):
    s1_dir, s2_dir, s1, s2 = two_stage_runs[model]
    assert s1["stage"] == "one_step" and s2["stage"] == "recursive"
    for run in (s1_dir, s2_dir):
        metrics = json.loads((run / "metrics.json").read_text())
        assert metrics["model"] == name
        evaluated = evaluate_run(run, accelerator="cpu")
        assert evaluated["model"] == name
        # evaluation extrapolates in either stage: frames 5..7 of 8 from the first 5
        assert evaluated["extrap_start"] == 5 and len(evaluated["mse"]["per_step"]) == 3
        assert all(v is not None and v >= 0 for v in evaluated["mse"]["per_step"])


def test_report_rows_follow_the_paper_networks(two_stage_runs, tmp_path):
    runs = [two_stage_runs[m][1] for m in ("tau", "simvp")]
    for run in runs:
        evaluate_run(run, accelerator="cpu")
    labels = [r["label"] for r in load_results(runs)]
    assert labels == ["SimVP-gSTA, stage 2", "TAU, stage 2"]  # ORDER, not the arguments
    written = build_report(runs, tmp_path / "report", sequences=[0])
    table = (tmp_path / "report" / "table1.md").read_text()
    assert "| SimVP-gSTA, stage 2 |" in table and "| TAU, stage 2 |" in table
    assert len(written["figure3"]) == 1
