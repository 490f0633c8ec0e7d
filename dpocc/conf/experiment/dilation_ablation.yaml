# @package _global_
# Does the dilated second layer of the dynamic prong help (paper, III-C)? The double prong with
# the CPU study's settings (experiment/cpu_study.yaml) and a fixed budget (below), both stages
# per job, its dynamic prong's two layers with dilation (1, 2), the paper's, against (1, 1)
# (experiments/dilation_ablation/):
#   python -m dpocc.train experiment=dilation_ablation data.root=outputs/cpu_study/data \
#       hydra.sweep.dir=outputs/dilation_ablation
#   python -m dpocc.report --sweep outputs/dilation_ablation --out experiments/dilation_ablation
defaults:
  - cpu_study
  - override /model: double_prong
  - override /size: demo
stages: [one_step, recursive]
test_after_fit: true     # every job's test metrics, for the sweep's table
# Bound by steps, not by time, so that a job's result does not depend on how busy the machine
# is: 6 epochs of 32 steps per stage, no time cap, one thread (bit-reproducible on CPU; two
# sweeps can share the 2 cores).
stage:
  max_epochs: 6
trainer:
  max_time: null
threads: 1
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      model.dynamic_dilation: "[1,2],[1,1]"
