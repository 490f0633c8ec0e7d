"""python -m dpocc.predict: a run's predictions on a split, equal to what the evaluation scores."""

from __future__ import annotations

import json

import numpy as np
import torch
from test_train import _cfg

from dpocc.forecaster import load_forecaster
from dpocc.predict import main, predict_windows
from dpocc.rundir import find_checkpoint
from dpocc.shards import ShardDataset
from dpocc.train import train


def test_predictions_are_the_evaluated_masses_of_each_window(toy_dataset, tmp_path, capsys):
    run = tmp_path / "run"
    train(_cfg(run, toy_dataset, "prednet", ["test_after_fit=false"]))
    out = tmp_path / "p.npz"
    main([str(run), "--split", "val", "--limit", "3", "--extrap-start", "4", "--out", str(out)])
    assert f"wrote {out}" in capsys.readouterr().out
    saved = np.load(out, allow_pickle=False)
    meta = json.loads(str(saved["meta"]))
    assert meta["split"] == "val" and meta["extrap_start"] == 4 and meta["model"] == "PredNet"
    assert meta["dataset"]["config_hash"]
    ds = ShardDataset(toy_dataset, split="val")
    assert saved["masses"].shape == (3, ds.sequence_length - 4, 2, *ds[0]["masses"].shape[-2:])
    assert saved["masses"].dtype == np.float16
    module = load_forecaster(find_checkpoint(run, "best"))
    module.configure_evaluation(4)
    module.eval()
    for i in range(3):
        item = ds[i]
        assert (str(saved["segments"][i]), int(saved["starts"][i])) == (
            item["segment"],
            item["start"],
        )
        with torch.no_grad():
            ref = module.predict_masses(
                {"masses": item["masses"][None], "mask": item["mask"][None]}
            )
        np.testing.assert_allclose(saved["masses"][i], ref[0].numpy(), atol=1e-3)
    again = predict_windows(run, toy_dataset, split="val", limit=3, extrap_start=4, batch_size=2)
    np.testing.assert_array_equal(again["masses"], saved["masses"])  # batch size changes nothing
