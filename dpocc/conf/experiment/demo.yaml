# @package _global_
# `make demo`'s training settings: minutes per network on a 2-core CPU. The paper's values are in
# experiment/paper.yaml; everything here is reduced on purpose, and chosen from measurements
# (experiments/demo/README.md).
demo_lr:             # larger than the paper's 1e-4 / 1e-5: only tens of steps here
  one_step: 1.0e-3
  recursive: 1.0e-3
stage:
  lr: ${demo_lr.${stage.name}}
  max_epochs: 2
data:
  batch_size: 4
  # 30 steps per epoch; dpocc/conf/pipeline/demo.yaml gives the slower networks fewer
  samples_per_epoch: 120
  val_limit: 16      # the first 16 validation windows
  num_workers: 0
trainer:
  log_every_n_steps: 4
  num_sanity_val_steps: 0
figure_every_n_epochs: 0  # the report draws the figures; each TensorBoard figure costs seconds
callbacks:
  progress: null     # no live bar: the demo log stays readable
