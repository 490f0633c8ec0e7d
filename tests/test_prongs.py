"""The double prong's per-prong signals: a hand-computed case, and a run that logs them."""

from __future__ import annotations

import json
import math

import pytest
import torch
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from dpocc.models import Prediction
from dpocc.prong_signals import ProngDiagnostics, prong_grad_norms
from dpocc.prongs import main, run_prong_signals
from dpocc.train import train
from tests.test_train import _cfg


def _window():
    """One window of 3 frames on a 1 x 2 grid; cell (0, 1) is dynamic in frames 1 and 2."""
    masses = torch.zeros(1, 3, 2, 1, 2)
    masses[0, :, 0, 0, 1] = torch.tensor([0.2, 0.8, 0.6])  # m(O) of the moving cell
    masses[0, :, 1, 0, 0] = 0.9  # m(F) of the static cell
    mask = torch.zeros(1, 3, 1, 2)
    mask[0, 1:, 0, 1] = 1
    mask[0, 0, 0, 1] = 1
    dynamic = torch.zeros_like(masses)
    dynamic[0, :, 0, 0, 1] = 0.5  # the dynamic prong says m(O) = 0.5 there
    conflict = torch.full((1, 3, 1, 2), 0.25)
    fused = torch.zeros_like(masses)
    fused[0, :, 0, 0, 1] = 0.3  # unnormalized: 0.3 / (1 - 0.25) = 0.4 normalized
    static = torch.zeros_like(masses)
    static[0, 2, 1, 0, 1] = 0.9  # frame 2: the static prong says free where the object is
    pred = Prediction(masses=fused, static=static, dynamic=dynamic, conflict=conflict)
    losses = {"loss_full": torch.tensor(0.1), "loss_dynamic": torch.tensor(2.0)}
    return masses, mask, pred, losses


def test_signals_on_a_hand_computed_window():
    masses, mask, pred, losses = _window()
    d = ProngDiagnostics()
    d.update(masses, mask, pred, first_target=1, extrap_start=None, losses=losses)
    out = d.compute()
    assert out["dynamic_cells"] == 2
    # |0.8 - 0.5| and |0.6 - 0.5|: 0.2 per cell
    assert out["dynamic_error"] == pytest.approx(0.2)
    # teacher forcing: persistence of frames 0 and 1 (0.2, 0.8) against 0.8, 0.6
    assert out["dynamic_persistence_error"] == pytest.approx((0.6 + 0.2) / 2)
    assert out["conflict"] == pytest.approx(0.25)
    # the prong's m(O) over the grid (0.5 in each frame) against the target's (0.8 + 0.6)
    assert out["dynamic_mass_ratio"] == pytest.approx(1.0 / 1.4)
    # fused m(O) = 0.4, m(F) = 0: p(O) = 0.2 + 0.5 = 0.7
    assert out["fused_p_occupied"] == pytest.approx(0.7)
    assert out["target_p_occupied"] == pytest.approx((0.9 + 0.8) / 2)
    assert out["loss_full"] == pytest.approx(0.1) and out["loss_dynamic"] == pytest.approx(2.0)
    # a perfect dynamic prong: frame 1 fuses with a vacuous static prong (K = 0, p(O) =
    # 0.8 + 0.1); frame 2 with m(F) = 0.9: K = 0.9 * 0.6 = 0.54, m(O) = 0.1 * 0.6 / 0.46,
    # m(F) = 0.9 * 0.4 / 0.46
    assert out["oracle_conflict"] == pytest.approx(0.54 / 2)
    frame2 = 0.5 * 0.06 / 0.46 + 0.5 * (1 - 0.36 / 0.46)
    assert out["oracle_p_occupied"] == pytest.approx((0.9 + frame2) / 2)
    # extrapolating from frame 1: persistence of frame 0 (0.2) for frames 1 and 2
    d = ProngDiagnostics()
    d.update(masses, mask, pred, first_target=1, extrap_start=1, losses=losses)
    assert d.compute()["dynamic_persistence_error"] == pytest.approx((0.6 + 0.4) / 2)


def test_no_dynamic_cell_gives_nan_not_zero():
    masses, mask, pred, losses = _window()
    d = ProngDiagnostics()
    d.update(masses, torch.zeros_like(mask), pred, 1, None, losses)
    assert math.isnan(d.compute()["dynamic_error"])


def test_grad_norms_of_each_prong():
    from dpocc.models import DoubleProng

    net = DoubleProng(static_stack_sizes=[2, 4], dynamic_stack_sizes=[2, 4])
    assert prong_grad_norms(net) == {"grad_norm_static": 0.0, "grad_norm_dynamic": 0.0}
    for p in net.static_prong.parameters():
        p.grad = torch.ones_like(p)
    n = sum(p.numel() for p in net.static_prong.parameters())
    assert prong_grad_norms(net)["grad_norm_static"] == pytest.approx(math.sqrt(n))


def test_a_double_prong_run_logs_its_prong_signals(toy_dataset, tmp_path):
    train(_cfg(tmp_path, toy_dataset, "double_prong"))
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    prongs = metrics["val"]["prongs"]
    assert prongs["dynamic_cells"] > 0
    for name in ("dynamic_error", "dynamic_persistence_error", "conflict", "fused_p_occupied"):
        assert 0 <= prongs[name] <= 2
    tags = set()
    for f in (tmp_path / "tb").rglob("events.out.tfevents.*"):  # the fit's and the test's
        tags |= set(EventAccumulator(str(f)).Reload().Tags()["scalars"])
    assert {"val/prongs/dynamic_error", "train/prongs/grad_norm_dynamic"} <= tags
    # the picture of one window's prongs, from the command line
    main([str(tmp_path), "--out", str(tmp_path / "prongs.png"), "--split", "val"])
    signals = run_prong_signals(tmp_path, split="val", extrap_start=3)
    assert signals["dynamic_cells"] > 0 and 0 <= signals["oracle_p_occupied"] <= 1
    from PIL import Image

    width, height = Image.open(tmp_path / "prongs.png").size
    assert height > width / 2  # six rows (inputs, truth, 4 predictions) of four columns


def test_the_prong_figure_refuses_a_network_without_prongs(toy_dataset, tmp_path, capsys):
    train(_cfg(tmp_path, toy_dataset, "prednet"))
    with pytest.raises(SystemExit):
        main([str(tmp_path), "--out", str(tmp_path / "x.png")])
    assert "has no prongs" in capsys.readouterr().err
