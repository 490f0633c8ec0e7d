# All visible GPUs of one machine. Inside a Hydra multirun only under hydra/launcher=slurm, where
# SLURM starts one process per GPU; refused under the other launchers (dpocc/cluster.py).
defaults:
  - gpu
devices: -1
strategy: ddp
