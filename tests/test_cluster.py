"""Cluster sweeps through the submitit launcher: the launcher configs, when DDP may run inside a
multirun, and a real two-job sweep through submitit's local executor (docs/cluster.md)."""

from __future__ import annotations

import json
import re

import pytest
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import OmegaConf, open_dict
from test_train import CONF, FAST, SMALL
from toydata import run_train_cli

from dpocc.cluster import SLURM_LAUNCHER, ddp_refusal
from dpocc.train import ConfigError, build, validate_config

submitit = pytest.importorskip(
    "submitit", reason="the cluster extra is not installed: pip install 'dpocc[cluster]'"
)
pytest.importorskip(
    "hydra_plugins.hydra_submitit_launcher",
    reason="the cluster extra is not installed: pip install 'dpocc[cluster]'",
)

SLURM_ENV = {  # what srun sets in the first of two tasks of one node
    "SLURM_JOB_ID": "4242",
    "SLURM_JOB_NAME": "train",
    "SLURM_NTASKS": "2",
    "SLURM_NTASKS_PER_NODE": "2",
    "SLURM_NNODES": "1",
    "SLURM_NODEID": "0",
    "SLURM_PROCID": "0",
    "SLURM_LOCALID": "0",
    "SLURM_NODELIST": "localhost",
}
DDP_CPU = [
    "trainer=ddp",
    "trainer.accelerator=cpu",
    "trainer.devices=2",
    "trainer.precision=32-true",
]


def _compose(overrides: list[str]):
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(str(CONF), version_base="1.3"):
        return compose("train", overrides=overrides, return_hydra_config=True)


def test_slurm_launcher_fields_become_sbatch_options(tmp_path, monkeypatch):
    """Each documented field of dpocc/conf/hydra/launcher/slurm.yaml reaches the sbatch script that
    submitit writes (rendered here without a cluster: the submission is stopped before sbatch)."""
    from hydra.core.singleton import Singleton
    from hydra_plugins.hydra_submitit_launcher.submitit_launcher import SlurmLauncher
    from submitit.slurm import slurm

    cfg = _compose(
        [
            "hydra/launcher=slurm",
            "hydra.launcher.partition=gpu",
            "hydra.launcher.account=proj7",
            "hydra.launcher.gpus_per_node=4",
            "hydra.launcher.cpus_per_task=6",
            "hydra.launcher.mem_gb=48",
            "hydra.launcher.timeout_min=90",
            "hydra.launcher.array_parallelism=1",
            "hydra.launcher.setup=[module load cuda]",
            f"hydra.sweep.dir={tmp_path}",
        ]
    )
    launcher_cfg = cfg.hydra.launcher
    assert launcher_cfg._target_ == SLURM_LAUNCHER
    assert launcher_cfg.tasks_per_node == 4  # follows gpus_per_node: one process per GPU
    params = {k: launcher_cfg[k] for k in launcher_cfg if k != "_target_"}
    launcher = SlurmLauncher(**params)
    launcher.config = cfg

    class Stop(Exception):
        pass

    def stop(self, command):
        raise Stop(self._make_submission_file_text(command, "uid"))

    monkeypatch.setattr(slurm.SlurmExecutor, "affinity", classmethod(lambda cls: 2))
    monkeypatch.setattr(slurm.SlurmExecutor, "_submit_command", stop)
    monkeypatch.setattr(Singleton, "get_state", staticmethod(dict))
    with pytest.raises(Stop) as stopped:
        launcher.launch([["loss.alpha=1"], ["loss.alpha=10"]], initial_job_idx=0)
    script = str(stopped.value)
    for line in (
        "--partition=gpu",
        "--account=proj7",
        "--gpus-per-node=4",
        "--ntasks-per-node=4",
        "--cpus-per-task=6",
        "--mem=48GB",
        "--time=90",
        "--nodes=1",
        "--array=0-1%1",
    ):
        assert f"#SBATCH {line}\n" in script, (line, script)
    assert "module load cuda\n" in script
    assert re.search(r"^srun .* -u -m submitit\.core\._submit ", script, re.M), script


@pytest.fixture
def multirun_config():
    """Install a composed config as the current Hydra multirun job's (what validate_config
    sees inside a sweep job) and remove it afterwards."""

    def install(overrides: list[str]):
        cfg = _compose(overrides)
        with open_dict(cfg):
            cfg.hydra.mode = RunMode.MULTIRUN
            cfg.hydra.runtime.output_dir = cfg.run_dir
        HydraConfig.instance().set_config(cfg)
        with open_dict(cfg):
            del cfg["hydra"]
        return cfg

    yield install
    HydraConfig.instance().cfg = None


def _job(toy_dataset, tmp_path, launcher: str, extra: list[str] = ()) -> list[str]:
    return [
        f"hydra/launcher={launcher}",
        "model=prednet",
        *SMALL["prednet"],
        *FAST,
        *DDP_CPU,
        f"data.root={toy_dataset}",
        f"run_dir={tmp_path}",
        *extra,
    ]


def test_ddp_in_a_slurm_sweep_job_is_allowed_and_lightning_takes_the_ranks_from_slurm(
    toy_dataset, tmp_path, monkeypatch, multirun_config
):
    from lightning.fabric.plugins.environments import SLURMEnvironment

    for k, v in SLURM_ENV.items():
        monkeypatch.setenv(k, v)
    cfg = multirun_config(_job(toy_dataset, tmp_path, "slurm", ["hydra.launcher.gpus_per_node=2"]))
    validate_config(cfg)  # no ConfigError
    _, _, trainer = build(cfg)
    env = trainer._accelerator_connector.cluster_environment
    assert isinstance(env, SLURMEnvironment) and env.creates_processes_externally
    # Lightning's launcher starts child processes only where the environment does not
    launcher = trainer.strategy.launcher
    assert launcher is None or launcher.cluster_environment is env
    assert (trainer.world_size, trainer.global_rank) == (2, 0)


def test_ddp_in_a_sweep_under_the_basic_launcher_is_refused_even_inside_slurm(
    toy_dataset, tmp_path, monkeypatch, multirun_config
):
    for k, v in SLURM_ENV.items():
        monkeypatch.setenv(k, v)
    cfg = multirun_config(_job(toy_dataset, tmp_path, "basic"))
    with pytest.raises(ConfigError, match="DDP inside a Hydra multirun is refused under Basic"):
        validate_config(cfg)


def test_ddp_in_a_local_submitit_sweep_is_refused(toy_dataset, tmp_path, multirun_config):
    cfg = multirun_config(_job(toy_dataset, tmp_path, "local"))
    with pytest.raises(ConfigError, match=r"refused under LocalLauncher.*hydra/launcher=slurm"):
        validate_config(cfg)


@pytest.mark.parametrize(
    ("launcher_extra", "trainer_extra", "slurm_env", "match"),
    [
        (["gpus_per_node=1"], ["devices=2"], True, r"tasks_per_node=1 but the trainer wants 2"),
        (["gpus_per_node=2"], ["devices=-1"], True, None),  # every GPU the job was given
        (["gpus_per_node=4"], ["devices=-1"], True, None),
        (["gpus_per_node=2", "tasks_per_node=1"], ["devices=-1"], True, "tasks_per_node=1"),
        (["gpus_per_node=2", "nodes=2"], ["devices=2"], True, r"nodes=2 but trainer\.num_nodes=1"),
        (["gpus_per_node=2", "nodes=2"], ["devices=2", "num_nodes=2"], True, None),
        (["gpus_per_node=2"], ["devices=2"], False, "not a SLURM task"),
    ],
)
def test_ddp_under_the_slurm_launcher_needs_one_task_per_device(
    launcher_extra, trainer_extra, slurm_env, match
):
    cfg = _compose(
        ["hydra/launcher=slurm", "trainer=ddp"]
        + [f"hydra.launcher.{x}" for x in launcher_extra]
        + [f"+trainer.{x}" if x.startswith("num_nodes") else f"trainer.{x}" for x in trainer_extra]
    )
    refusal = ddp_refusal(cfg.trainer, cfg.hydra.launcher, slurm_env=slurm_env)
    if match is None:
        assert refusal is None
    else:
        assert refusal is not None and re.search(match, refusal), refusal


@pytest.mark.slow  # two submitit processes, each a training
def test_two_job_sweep_through_submitit_local(toy_dataset, tmp_path):
    """Each job runs in its own process started by submitit and gets its own run directory,
    config, metrics and TensorBoard events."""
    sweep = tmp_path / "sweep"
    res = run_train_cli(
        [
            "-m",
            "hydra/launcher=local",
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
    runs = sorted(p for p in sweep.iterdir() if p.is_dir() and not p.name.startswith("."))
    assert [r.name.split("_")[0] for r in runs] == ["0", "1"]
    pids = set()
    for run, alpha in zip(runs, (1.0, 100.0), strict=True):
        metrics = json.loads((run / "metrics.json").read_text())
        assert metrics["alpha"] == alpha and 0 <= metrics["val"]["mse"]["mean"] <= 1
        assert OmegaConf.load(run / "config.yaml").loss.alpha == alpha
        assert (run / metrics["last_checkpoint"]).is_file()  # relative to the run directory
        events = list((run / "tb").glob("events.out.tfevents.*"))
        assert events
        pids |= {e.name.split(".")[-2] for e in events}  # events.out.tfevents.<t>.<host>.<pid>.<n>
    assert len(pids) == 2, pids  # one process per job
    results = list((sweep / ".submitit").glob("*/*_result.pkl"))
    assert len(results) == 2, results


@pytest.mark.slow
def test_ddp_sweep_through_the_slurm_launcher_on_a_stand_in_for_slurm(toy_dataset, tmp_path):
    """The real hydra/launcher=slurm path end to end, with sbatch, srun and sacct replaced by
    tests/fakeslurm.py: two jobs (a job array), each srun-started as two tasks that Lightning
    ranks from SLURM's variables into one DDP group (CPU, gloo)."""
    import os
    import subprocess
    import sys

    import fakeslurm

    fakeslurm.install(tmp_path / "bin", tmp_path / "slurm")
    sweep = tmp_path / "sweep"
    env = {
        **os.environ,
        "PATH": f"{tmp_path / 'bin'}{os.pathsep}{os.environ['PATH']}",
        "FAKE_SLURM_DIR": str(tmp_path / "slurm"),
        "PYTHONWARNINGS": "ignore",
    }
    args = [
        "-m",
        "hydra/launcher=slurm",
        "hydra.launcher.gpus_per_node=2",  # so 2 tasks per node
        "hydra.launcher.array_parallelism=1",  # one job at a time on this small machine
        *DDP_CPU,
        "loss.alpha=1,10",
        "model=prednet",
        f"data.root={toy_dataset}",
        *SMALL["prednet"],
        *FAST,
        f"hydra.sweep.dir={sweep}",
    ]
    res = subprocess.run(
        [sys.executable, "-m", "dpocc.train", *args],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert res.returncode == 0, res.stderr[-3000:]
    runs = sorted(p for p in sweep.iterdir() if p.is_dir() and not p.name.startswith("."))
    assert [json.loads((r / "metrics.json").read_text())["alpha"] for r in runs] == [1.0, 10.0]
    jobs = sorted((sweep / ".submitit").glob("*_[0-9]"))
    assert len(jobs) == 2, jobs
    for job in jobs:
        assert len(list(job.glob("*_result.pkl"))) == 2  # two srun tasks per job
        logs = "".join(f.read_text() for f in job.glob("*_log.err"))
        assert "GLOBAL_RANK: 1, MEMBER: 2/2" in logs, logs[-3000:]
        assert "Starting with 2 processes" in logs
