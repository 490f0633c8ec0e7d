# Each job of a multirun is its own SLURM job, submitted with sbatch by submitit (the
# hydra-submitit-launcher plugin: pip install 'dpocc[cluster]'); docs/cluster.md.
#   python -m dpocc.train -m hydra/launcher=slurm hydra.launcher.partition=gpu loss.alpha=1,10,100
# The command waits for its jobs and prints where each one's log is (<sweep dir>/.submitit/).
# Every field below is an sbatch option; any other one goes in additional_parameters.
defaults:
  - submitit_slurm
  - _self_

partition: null        # --partition: the GPU partition (null: the cluster's default partition)
account: null          # --account: the account charged, where the cluster asks for one
qos: null              # --qos
gpus_per_node: 1       # --gpus-per-node: GPUs of each job; trainer=ddp (devices=-1) trains on all
tasks_per_node: ${.gpus_per_node}  # --ntasks-per-node: one process per GPU, ranked by Lightning
cpus_per_task: 8       # --cpus-per-task: CPUs of each process (data.num_workers + 1 at least)
mem_gb: 64             # --mem, in GB per node
timeout_min: 720       # --time, in minutes; a job past it is stopped (resume: ckpt_path=last)
nodes: 1               # --nodes; set trainer.num_nodes to the same number
array_parallelism: 32  # at most this many jobs of the sweep run at once (--array=...%N)
setup: []              # shell lines before srun, e.g. ["module load cuda", "source .venv/bin/activate"]
additional_parameters: {}  # other sbatch options, e.g. {constraint: a100, mail-type: END}
