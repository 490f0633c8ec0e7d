"""Training: the LightningModule, the two stages, sweeps and config errors (issue 6); resuming is
tested in test_resume.py."""

from __future__ import annotations

import json
from pathlib import Path

import hydra
import lightning as L
import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf
from toydata import make_toy_dataset, run_train_cli

from dpocc.errors import NonFiniteWeightsError
from dpocc.shards import ShardDataset, ShardError
from dpocc.train import ConfigError, build, train, validate_config

REPO = Path(__file__).resolve().parents[1]
CONF = REPO / "dpocc" / "conf"

# Small versions of each network for 16 x 16 toy grids (same code paths as the paper's sizes).
SMALL = {
    "prednet": ["model.stack_sizes=[2,8,16]"],
    "double_prong": ["model.static_stack_sizes=[2,8,16]", "model.dynamic_stack_sizes=[2,8]"],
    "predrnnpp": ["model.hidden_channels=8", "model.kernel_size=3"],
    "mim": ["model.hidden_channels=8", "model.height=16", "model.width=16"],
    "simvp": ["model.hid_S=4", "model.hid_T=16"],
    "tau": ["model.hid_S=4", "model.hid_T=16"],
}
# threads=1: runs compared bit for bit need a fixed thread count (threads=auto may switch).
FAST = ["debug=fast", "~callbacks.progress", "stage.sequence_length=8", "threads=1"]


def compose_train(overrides: list[str]):
    with initialize_config_dir(str(CONF), version_base="1.3"):
        return compose("train", overrides=overrides)


def _cfg(tmp: Path, data: Path, model: str = "prednet", extra: list[str] = ()):
    return compose_train(
        [f"model={model}", *SMALL[model], *FAST, f"data.root={data}", f"run_dir={tmp}", *extra]
    )


def _fixed_batch(data: Path) -> dict[str, torch.Tensor]:
    ds = ShardDataset(data, "train")
    items = [ds[i] for i in (0, 5)]
    return {k: torch.stack([it[k] for it in items]) for k in ("masses", "mask")}


SLOW_RECURSIVE = {"mim", "predrnnpp"}  # recursive backprop through 5 fed-back steps: seconds each


@pytest.mark.parametrize(
    "model",
    [pytest.param(m, marks=pytest.mark.slow) if m in SLOW_RECURSIVE else m for m in sorted(SMALL)],
)
@pytest.mark.parametrize("extrap_start", [3])
def test_recursive_stage_overfits_a_fixed_batch(toy_dataset, tmp_path, model, extrap_start):
    _overfit(toy_dataset, tmp_path, model, extrap_start)


@pytest.mark.parametrize("model", sorted(SMALL))
def test_one_step_stage_overfits_a_fixed_batch(toy_dataset, tmp_path, model):
    _overfit(toy_dataset, tmp_path, model, None)


def _overfit(toy_dataset, tmp_path, model, extrap_start):
    """A few Adam steps on one fixed batch must lower the loss. The residual output head starts
    at persistence, already a fair prediction of the toy frames, and its corrections start at
    zero, so in 24 steps the loss falls by 2.5-9 % (measured), not more."""
    cfg = _cfg(tmp_path, toy_dataset, model)
    torch.manual_seed(0)
    module = hydra.utils.instantiate(cfg.module, _recursive_=False, extrap_start=extrap_start)
    batch = _fixed_batch(toy_dataset)
    opt = torch.optim.Adam(module.parameters(), lr=1e-2)
    losses = []
    for _ in range(24):
        loss, _ = module._loss(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert all(torch.isfinite(torch.tensor(losses)))
    assert losses[-1] < 0.985 * losses[0], losses


def _net_state(ckpt: Path) -> dict[str, torch.Tensor]:
    sd = torch.load(ckpt, map_location="cpu", weights_only=False)["state_dict"]
    return {k: v for k, v in sd.items() if k.startswith("net.")}


def test_stage2_starts_from_stage1_weights(toy_dataset, tmp_path):
    s1 = train(_cfg(tmp_path / "s1", toy_dataset, "double_prong"))
    last = tmp_path / "s1" / s1["last_checkpoint"]  # relative to the run directory
    assert s1["stage"] == "one_step" and last.is_file()
    cfg2 = _cfg(
        tmp_path / "s2",
        toy_dataset,
        "double_prong",
        ["stage=recursive", "stage.sequence_length=8", f"init_from={last}"],
    )
    _, module, _ = build(cfg2)
    assert module.extrap_start == 5 and module.lr == pytest.approx(1e-5)
    expected = _net_state(last)
    got = {f"net.{k}": v for k, v in module.net.state_dict().items()}
    assert expected.keys() == got.keys()
    for k, v in expected.items():
        assert torch.equal(v, got[k]), k
    # a fresh module differs: the test can fail
    torch.manual_seed(123)
    stage2 = ["stage=recursive", "stage.sequence_length=8"]
    _, fresh, _ = build(_cfg(tmp_path / "s3", toy_dataset, "double_prong", stage2))
    assert any(not torch.equal(v, fresh.net.state_dict()[k[4:]]) for k, v in expected.items())


def test_init_from_mismatching_checkpoint_is_a_clear_error(toy_dataset, tmp_path):
    s1 = train(_cfg(tmp_path / "a", toy_dataset, "prednet"))
    ckpt = tmp_path / "a" / s1["last_checkpoint"]
    cfg = _cfg(tmp_path / "b", toy_dataset, "double_prong", [f"init_from={ckpt}"])
    with pytest.raises(ConfigError) as info:
        build(cfg)
    assert str(info.value) == (
        f"init_from={ckpt}: the checkpoint holds a PredNet, this run builds a DoubleProng; pass "
        "model= of the checkpoint's network, or a checkpoint of a DoubleProng"
    )
    # The same network with other sizes: counts and one example, not every key.
    wider = ["model.stack_sizes=[2,8,24]", f"init_from={ckpt}"]
    run = f"run_dir={tmp_path / 'c'}"
    cfg = compose_train(["model=prednet", *wider, *FAST, f"data.root={toy_dataset}", run])
    with pytest.raises(ConfigError) as info:
        build(cfg)
    msg = str(info.value)
    assert msg.startswith(
        f"init_from={ckpt}: the checkpoint's PredNet weights do not fit this run's PredNet (0 "
        "missing, 0 unexpected, "
    )
    assert "\n" not in msg and len(msg) < 400, msg
    assert "there," in msg and "here" in msg and "other model.* sizes" in msg


class _PoisonWeights(L.Callback):
    """Puts a NaN into one weight after the training step ``at``."""

    def __init__(self, at: int) -> None:
        self.at = at

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        if trainer.global_step == self.at:
            with torch.no_grad():
                next(pl_module.net.parameters()).view(-1)[0] = float("nan")


def test_non_finite_weights_stop_the_run_and_are_never_saved(toy_dataset, tmp_path):
    extra = ["stage.max_epochs=2", "data.samples_per_epoch=4", "test_after_fit=false"]
    cfg = _cfg(tmp_path, toy_dataset, "prednet", extra)
    datamodule, module, trainer = build(cfg)
    trainer.callbacks.insert(0, _PoisonWeights(at=3))  # epoch 1, after epoch 0's checkpoints
    with pytest.raises(NonFiniteWeightsError) as info:
        trainer.fit(module, datamodule=datamodule)
    msg = str(info.value)
    assert msg.startswith("training step 3 (epoch 1, batch 0 (windows segment@start: toy-")
    assert "non-finite weights in 1 tensors, first net." in msg
    ckpts = sorted(p.name for p in (tmp_path / "checkpoints").glob("*.ckpt"))
    assert "last.ckpt" in ckpts and "interrupted.ckpt" not in ckpts  # epoch 0's, no new one
    for name in ckpts:
        state = torch.load(tmp_path / "checkpoints" / name, weights_only=False)["state_dict"]
        assert all(torch.isfinite(v).all() for v in state.values() if v.is_floating_point())
    assert torch.load(tmp_path / "checkpoints" / "last.ckpt", weights_only=False)["epoch"] == 0
    # A checkpoint of such weights is refused whoever asks for it.
    with pytest.raises(NonFiniteWeightsError, match="refusing to save a checkpoint"):
        trainer.save_checkpoint(tmp_path / "manual.ckpt")
    assert not (tmp_path / "manual.ckpt").exists()


def _with_nan_masses(src: Path, dst: Path, frame: int) -> list[Path]:
    """A copy of the toy dataset whose training segments hold a NaN mass at ``frame``, with
    valid checksums."""
    import shutil

    from dpocc.shards.writer import _write_npy

    shutil.copytree(src, dst)
    man = json.loads((dst / "manifest.json").read_text())
    paths = []
    for name in man["splits"]["train"]["segments"]:
        rec = man["segments"][name]
        path = dst / rec["dir"] / "masses.npy"
        masses = np.load(path)
        masses[frame, 0, 4, 5] = np.nan
        rec["files"]["masses"] = _write_npy(path, masses)
        paths.append(path)
    (dst / "manifest.json").write_text(json.dumps(man))
    return paths


def test_nan_in_a_shard_fails_on_open_naming_file_and_frame(toy_dataset, tmp_path):
    paths = _with_nan_masses(toy_dataset, tmp_path / "data", frame=6)
    cfg = _cfg(tmp_path / "run", tmp_path / "data", "prednet")
    with pytest.raises(ShardError) as info:
        train(cfg)
    msg = str(info.value)
    assert any(
        msg.startswith(f"{p}: frame 6: invalid masses at row 4, col 5: m(O)=nan") for p in paths
    )
    assert "the data is at fault" in msg
    ckpt_dir = tmp_path / "run" / "checkpoints"
    for ckpt in ckpt_dir.glob("*.ckpt") if ckpt_dir.exists() else ():
        state = torch.load(ckpt, weights_only=False)["state_dict"]
        assert all(torch.isfinite(v).all() for v in state.values() if v.is_floating_point())


def test_a_split_without_windows_is_refused_before_any_work(toy_dataset, tmp_path):
    import shutil

    from dpocc.shards import build_manifest, read_segment_record, write_manifest

    data = tmp_path / "data"
    shutil.copytree(toy_dataset, data)
    man = json.loads((data / "manifest.json").read_text())
    records = [read_segment_record(data, n) for n in man["segment_order"]]
    dataset = {  # the toy dataset's settings, with training windows in runs of >= 30 frames
        "sequence_length": 8,
        "split": {"seed": 0, "fractions": {"train": 0.5, "val": 0.25, "test": 0.25}},
        "train": {"min_run": 30},
        "val": {"stride": 4},
    }
    kw = {"settings": {"dataset": dataset}, "segment_hash": "toy", "grid": man["grid"]}
    write_manifest(data, build_manifest(records, dataset=dataset, **kw))
    with pytest.raises(ShardError) as info:
        validate_config(_cfg(tmp_path, data, "prednet"))
    assert str(info.value) == (
        f"data.root={data}: the train split has no windows: its 2 segments (24 frames each) have "
        "no run of 30 consecutive frames with moving objects (the longest: 24; a training window "
        "needs max(dataset.train.min_run, sequence_length) = 30): generate more or longer "
        "segments, or a larger grid"
    )


def test_run_directory_holds_config_checkpoints_events_and_metrics(toy_dataset, tmp_path):
    summary = train(_cfg(tmp_path, toy_dataset, "prednet"))
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["model"] == "PredNet" and metrics["parameters"] == summary["parameters"]
    for split in ("val", "test"):
        assert len(metrics[split]["mse"]["per_step"]) == 7  # frames 1..7 of 8
        assert 0 <= metrics[split]["mse"]["mean"] <= 1
    saved = OmegaConf.load(tmp_path / "config.yaml")
    assert saved.model._target_ == "dpocc.models.PredNet"
    assert list((tmp_path / "tb").glob("events.out.tfevents.*"))
    assert (tmp_path / "checkpoints" / "last.ckpt").is_file()
    assert (tmp_path / metrics["last_checkpoint"]) == tmp_path / "checkpoints" / "last.ckpt"
    assert (tmp_path / metrics["best_checkpoint"]).is_file()


@pytest.mark.parametrize("name", sorted(p.stem for p in (CONF / "experiment").glob("*.yaml")))
def test_every_experiment_config_composes_and_instantiates(toy_dataset, tmp_path, name):
    overrides = [
        f"experiment={name}",
        f"data.root={toy_dataset}",
        f"run_dir={tmp_path}",
        "stage.sequence_length=8",
    ]
    if not torch.cuda.is_available():
        overrides += ["trainer.accelerator=cpu", "trainer.devices=1", "trainer.precision=32-true"]
    cfg = compose_train(overrides)
    OmegaConf.resolve(cfg)
    _, module, trainer = build(cfg)
    assert module.alpha == cfg.loss.alpha
    assert trainer.max_epochs == cfg.stage.max_epochs


def test_paper_experiment_carries_the_paper_values(toy_dataset, tmp_path):
    for stage, lr in (("one_step", 1e-4), ("recursive", 1e-5)):
        cfg = compose_train(["experiment=paper", f"stage={stage}", f"run_dir={tmp_path}"])
        assert cfg.stage.lr == pytest.approx(lr)
        assert (cfg.data.batch_size, cfg.data.samples_per_epoch) == (16, 2000)
        assert (cfg.stage.max_epochs, cfg.loss.alpha) == (60, 10.0)


@pytest.mark.parametrize(
    ("extra", "error", "match"),
    [
        (["loss.alpha=-1"], ConfigError, r"loss\.alpha must be a finite number >= 0, got -1"),
        (["stage.extrap_start=8"], ConfigError, r"stage\.extrap_start .* \[1, 7\], got 8"),
        (["stage.sequence_length=20"], ConfigError, "has windows of 8 frames"),
        (["stage.lr=0"], ConfigError, r"stage\.lr must be > 0"),
    ],
)
def test_bad_config_fails_before_any_work(toy_dataset, tmp_path, extra, error, match):
    with pytest.raises(error, match=match):
        validate_config(_cfg(tmp_path, toy_dataset, "prednet", extra))


def test_grid_not_divisible_by_downsampling(tmp_path):
    data = make_toy_dataset(tmp_path / "d18", segments=2, frames=10, grid=18)
    with pytest.raises(ConfigError, match=r"grid 18x18 .* not divisible .* factor 4"):
        validate_config(_cfg(tmp_path, data, "prednet"))


def test_data_directory_without_shards(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(ShardError, match=r"no manifest\.json"):
        validate_config(_cfg(tmp_path, tmp_path / "empty", "prednet"))
    with pytest.raises(ShardError, match="no such directory"):
        validate_config(_cfg(tmp_path, tmp_path / "missing", "prednet"))


def test_unknown_model_lists_the_choices_in_one_line(tmp_path):
    res = run_train_cli(["model=convlstm9000"], tmp_path)
    assert res.returncode == 1
    assert res.stderr.strip().splitlines() == [
        "dpocc.train: error: model=convlstm9000: Could not find 'model/convlstm9000'; model is "
        "one of double_prong, mim, prednet, predrnnpp, simvp, tau"
    ]
    assert "double_prong" in res.stderr and "predrnnpp" in res.stderr


@pytest.mark.slow
def test_ddp_inside_multirun_is_refused(toy_dataset, tmp_path):
    res = run_train_cli(
        [
            "-m",
            "trainer=ddp",
            "model=prednet",
            f"data.root={toy_dataset}",
            *SMALL["prednet"],
            *FAST,
            f"hydra.sweep.dir={tmp_path / 'sweep'}",
        ],
        tmp_path,
    )
    assert res.returncode == 1
    # one line, no traceback
    last = res.stderr.strip().splitlines()[-1]
    assert last.startswith("dpocc.train: error: job 0 (")  # the job's overrides, then the error
    assert "): DDP inside a Hydra multirun is refused" in last
    assert "Traceback" not in res.stderr


def test_a_multirun_checks_every_jobs_config_before_the_first_job_starts(toy_dataset, tmp_path):
    """``-m loss.alpha=1,-1`` once trained job 0 to the end before refusing job 1."""
    sweep = tmp_path / "sweep"
    common = [f"data.root={toy_dataset}", *SMALL["prednet"], *FAST, f"hydra.sweep.dir={sweep}"]
    res = run_train_cli(["-m", "loss.alpha=1,-1", "model=prednet", *common], tmp_path)
    assert res.returncode == 1
    assert res.stderr.strip().splitlines()[-1] == (
        "dpocc.train: error: job 1 (loss.alpha=-1): loss.alpha must be a finite number >= 0, "
        "got -1; no job was started"
    )
    assert "Traceback" not in res.stderr
    assert not list(sweep.rglob("config.yaml")) and not list(sweep.rglob("*.ckpt"))
    # each stage of a job with stages=[...] is checked too: 5-frame windows fit stage 1, not
    # stage 2's 5 input frames
    short = make_toy_dataset(tmp_path / "short", segments=4, frames=12, sequence_length=5)
    args = ["-m", "stages=[one_step,recursive]", "loss.alpha=1,10", "model=prednet"]
    args += [f"data.root={short}", *SMALL["prednet"], *FAST, "stage.sequence_length=5"]
    res = run_train_cli([*args, f"hydra.sweep.dir={tmp_path / 'staged'}"], tmp_path)
    assert res.returncode == 1
    assert res.stderr.strip().splitlines()[-1] == (
        "dpocc.train: error: job 0 (loss.alpha=1), stage recursive: stage.extrap_start must be "
        "null (teacher forcing) or an integer in [1, sequence_length - 1] = [1, 4], got 5; no "
        "job was started"
    )
    assert not list((tmp_path / "staged").rglob("*.ckpt"))


def test_alpha_multirun_gives_one_run_directory_per_value(toy_dataset, tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    sweep = tmp_path / "sweep"
    res = run_train_cli(
        [
            "-m",
            "loss.alpha=1,100",
            "model=prednet",
            f"data.root={toy_dataset}",
            *SMALL["prednet"],
            *FAST,
            f"hydra.sweep.dir={sweep}",
        ],
        tmp_path,
    )
    assert res.returncode == 0, res.stderr[-3000:]
    runs = sorted(p for p in sweep.iterdir() if p.is_dir() and (p / "metrics.json").exists())
    assert [json.loads((r / "metrics.json").read_text())["alpha"] for r in runs] == [1.0, 100.0]
    for run in runs:
        acc = EventAccumulator(str(run / "tb"))
        acc.Reload()
        scalars = set(acc.Tags()["scalars"])
        assert {"val/mse", "val/is", "test/mse", "train/loss_step"} <= scalars
        assert "val/mse/step_01" in scalars
        assert any("lr" in t for t in scalars)
        assert "val/prediction" in acc.Tags()["images"]
        hp_files = list((run / "tb").glob("events.out.tfevents.*"))
        assert any(b"_hparams_/experiment" in f.read_bytes() for f in hp_files)


def test_a_callback_set_to_false_is_off_and_the_csv_logger_alone_works(toy_dataset, tmp_path):
    """callbacks.progress=false once crashed ('bool' object has no attribute '_target_'), and
    logger=csv alone crashed in log_hyperparams."""
    train(_cfg(tmp_path, toy_dataset, "prednet", ["+callbacks.progress=false", "logger=csv"]))
    assert (tmp_path / "metrics.json").is_file()
    assert (tmp_path / "csv" / "metrics.csv").is_file()
    assert "alpha" in (tmp_path / "csv" / "hparams.yaml").read_text()


def test_a_callback_that_is_not_a_config_is_named(toy_dataset, tmp_path):
    with pytest.raises(ConfigError, match=r"callbacks\.progress=7: expected a config"):
        train(_cfg(tmp_path / "r", toy_dataset, "prednet", ["+callbacks.progress=7"]))
