"""When a Hydra multirun may train with DDP (docs/cluster.md).

Lightning's ``ddp`` strategy normally starts the other ranks itself by re-running the command
line. Inside a multirun under Hydra's basic launcher those ranks would re-run the whole sweep,
so they could train different sweep values: :mod:`dpocc.train` refuses it.

Under the submitit SLURM launcher (``hydra/launcher=slurm``) every job of the sweep is its own
SLURM job, and ``srun`` starts one process per task, each running that job's config. Lightning
then finds its SLURM environment (``SLURM_NTASKS``, ``SLURM_PROCID``, ...), takes the ranks from
it and starts no process. That is the normal way to train on several GPUs of a cluster node, and
it is allowed when the job's tasks match Lightning's devices (one process per GPU).
"""

from __future__ import annotations

from typing import Any

from omegaconf import DictConfig

__all__ = ["SLURM_LAUNCHER", "ddp_refusal", "devices_per_node", "launcher_config"]

#: ``_target_`` of the submitit launcher that submits each job to SLURM.
SLURM_LAUNCHER = "hydra_plugins.hydra_submitit_launcher.submitit_launcher.SlurmLauncher"


def devices_per_node(trainer_cfg: DictConfig, launcher_cfg: DictConfig) -> int | None:
    """The processes Lightning wants on each node: ``trainer.devices`` as a count; ``-1`` or
    ``"auto"`` (every visible GPU) is what the job was given, ``hydra.launcher.gpus_per_node``.
    None when it cannot be told."""
    devices = trainer_cfg.get("devices", 1)
    if isinstance(devices, int) and devices > 0:
        return devices
    if isinstance(devices, str) and devices.strip().isdigit() and int(devices) > 0:
        return int(devices)
    if isinstance(devices, str) and "," in devices:
        return len([d for d in devices.split(",") if d.strip()])
    if not isinstance(devices, int | str) and devices is not None:  # a list of device indices
        return len(list(devices))
    gpus = launcher_cfg.get("gpus_per_node")
    return int(gpus) if gpus else None


def ddp_refusal(
    trainer_cfg: DictConfig, launcher_cfg: DictConfig | None, slurm_env: bool | None = None
) -> str | None:
    """Why a DDP training inside a multirun is refused, or None when it is allowed.

    Args:
        trainer_cfg: the job's ``trainer`` config.
        launcher_cfg: the multirun's ``hydra.launcher`` config.
        slurm_env: whether this process runs inside SLURM tasks that Lightning will rank
            (default: ask Lightning, ``SLURMEnvironment.detect()``).
    """
    target = str((launcher_cfg or {}).get("_target_", ""))
    if target != SLURM_LAUNCHER:
        name = target.rsplit(".", 1)[-1] or "this launcher"
        return (
            f"DDP inside a Hydra multirun is refused under {name}: Lightning's ddp strategy "
            "re-launches the script, so ranks could run different sweep values. Run the sweep on "
            "one device per job (trainer=gpu), launch each configuration as its own single run "
            "with trainer=ddp, or on a SLURM cluster use hydra/launcher=slurm, which gives every "
            "job its own SLURM job with one process per GPU (docs/cluster.md)."
        )
    assert launcher_cfg is not None
    tasks = int(launcher_cfg.get("tasks_per_node") or 1)
    want = devices_per_node(trainer_cfg, launcher_cfg)
    if want != tasks:
        return (
            f"DDP under hydra/launcher=slurm needs one SLURM task per device: "
            f"hydra.launcher.tasks_per_node={tasks} but the trainer wants {want} devices per node "
            f"(trainer.devices={trainer_cfg.get('devices')!r}, "
            f"hydra.launcher.gpus_per_node={launcher_cfg.get('gpus_per_node')!r}); set "
            "hydra.launcher.gpus_per_node=N (tasks_per_node follows it) and trainer.devices=N or -1"
        )
    nodes = int(launcher_cfg.get("nodes") or 1)
    num_nodes = int(trainer_cfg.get("num_nodes", 1) or 1)
    if nodes != num_nodes:
        return (
            f"DDP under hydra/launcher=slurm: hydra.launcher.nodes={nodes} but "
            f"trainer.num_nodes={num_nodes}; set both to the same number"
        )
    if slurm_env is None:
        slurm_env = _slurm_env_detected()
    if not slurm_env:
        return (
            "DDP under hydra/launcher=slurm, but this process is not a SLURM task (no "
            "SLURM_NTASKS, or an interactive job name), so Lightning would re-launch the script "
            "itself; let the launcher submit the job (sbatch + srun start one task per GPU)"
        )
    return None


def _slurm_env_detected() -> bool:
    from lightning.fabric.plugins.environments import SLURMEnvironment

    return bool(SLURMEnvironment.detect())


def launcher_config() -> Any:
    """The current multirun's ``hydra.launcher`` config, or None outside Hydra."""
    from hydra.core.hydra_config import HydraConfig

    if not HydraConfig.initialized():
        return None
    return HydraConfig.get().get("launcher")
