# @package _global_
# `make demo`'s training settings: a few minutes per network on a 2-core CPU. The paper's values
# are in experiment/paper.yaml (SPEC section 6); everything here is reduced on purpose.
demo_lr:             # larger than the paper's 1e-4 / 1e-5: only a few hundred steps here
  one_step: 1.0e-3
  recursive: 3.0e-4
stage:
  lr: ${demo_lr.${stage.name}}
  max_epochs: 3
data:
  batch_size: 4
  samples_per_epoch: 48
  val_limit: 16      # the first 16 validation windows
  num_workers: 0
trainer:
  log_every_n_steps: 4
  num_sanity_val_steps: 0
figure_every_n_epochs: 1
callbacks:
  progress: null     # no live bar: the demo log stays readable
