# The submitit launcher with its local executor: each job of a multirun is its own process on
# this machine, started and collected as on a cluster (pip install 'dpocc[cluster]'). For trying
# a cluster sweep before submitting it (hydra/launcher=slurm); docs/cluster.md.
#   python -m dpocc.train -m hydra/launcher=local loss.alpha=1,100 ...
# DDP stays refused here: there is no SLURM to start one process per GPU.
defaults:
  - submitit_local
  - _self_

gpus_per_node: null    # GPUs given to each job (CUDA_VISIBLE_DEVICES); null: none asked for
tasks_per_node: 1      # processes per job
cpus_per_task: null    # CPUs of each job (null: no limit)
timeout_min: 60        # a job past it is stopped, in minutes
