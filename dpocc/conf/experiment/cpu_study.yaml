# @package _global_
# The CPU study's training settings (`python -m dpocc.pipeline cpu_study`,
# experiments/cpu_study/README.md): both stages of every network, each until its validation MSE
# stops improving or its epochs or time run out, within 3 hours on 2 CPU cores in all.
defaults:
  - override /logger: all  # CSV beside TensorBoard: the report draws the validation curves from it

cpu_lr:              # the demo's: larger than the paper's 1e-4 / 1e-5, for hundreds of steps
  one_step: 1.0e-3
  recursive: 1.0e-3
stage:
  lr: ${cpu_lr.${stage.name}}
  max_epochs: 10     # at most 320 steps per stage
data:
  batch_size: 4
  eval_batch_size: 8
  samples_per_epoch: 128   # 32 steps per epoch
  val_limit: null    # all 54 validation windows (generated 1 s apart)
  num_workers: 0
trainer:
  log_every_n_steps: 8
  num_sanity_val_steps: 0
  # A cap, so that the study keeps to its 3 hours on a busy machine: no stage trains longer.
  max_time: "00:00:16:00"
callbacks:
  progress: null     # no live bar: the log stays readable
  early_stopping:
    # Stop when val/mse (the checkpoint's metric) has not improved for 3 epochs.
    _target_: lightning.pytorch.callbacks.EarlyStopping
    monitor: val/mse
    mode: min
    patience: 3
figure_every_n_epochs: 0  # the report draws the figures
