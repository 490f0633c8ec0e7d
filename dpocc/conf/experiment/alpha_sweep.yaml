# @package _global_
# How much weight should the full-eOGM term get? The paper picked alpha = 10 on validation
# (paper, IV-B). The double prong with the CPU study's settings (experiment/cpu_study.yaml) and a
# fixed budget (below), both stages per job, one job per value (experiments/alpha_sweep/README.md):
#   python -m dpocc.train experiment=alpha_sweep data.root=outputs/cpu_study/data \
#       hydra.sweep.dir=outputs/alpha_sweep
#   python -m dpocc.report --sweep outputs/alpha_sweep --out experiments/alpha_sweep
# alpha = 0 (the dynamic cells alone) is one more job: loss.alpha=0,1,10,100.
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
      loss.alpha: 1,10,100
