# @package _global_
# The converged study's training settings (`python -m dpocc.pipeline converged`,
# experiments/converged/README.md): both stages of every network, each until its validation MSE
# has not improved for 3 epochs, on 2 CPU cores in under 170 minutes in all.
defaults:
  - override /logger: all  # CSV beside TensorBoard: the report draws the validation curves from it

converged_lr:
  one_step: 1.0e-3
  # Stage 2 at a tenth of stage 1's rate, for every network: at 1e-4 the double prong's stage 2
  # kept twice the dynamic mass and scored its best dynamic MSE
  # (experiments/double_prong_diagnosis/, run E2).
  recursive: 1.0e-4
stage:
  lr: ${converged_lr.${stage.name}}
  # Caps that early stopping should never reach (stage 1 of the double prong and PredNet stopped
  # after 23 and 19 epochs on the same scale: experiments/learning_curves/); metrics.json
  # records which one ended a run (stopped_by).
  max_epochs: 40
data:
  batch_size: 4
  eval_batch_size: 8
  samples_per_epoch: 128   # 32 steps per epoch
  val_limit: null          # every validation window, every epoch
  num_workers: 0
# Two runs side by side on the 2 cores (the preset's jobs: 2), one thread each: fixed, so that a
# run does not re-tune its threads while the other one runs.
threads: 1
trainer:
  log_every_n_steps: 8
  num_sanity_val_steps: 0
  max_time: "00:00:20:00"  # a cap per stage against a stalled machine
callbacks:
  progress: null     # no live bar: the logs stay readable
  early_stopping:
    _target_: lightning.pytorch.callbacks.EarlyStopping
    monitor: val/mse
    mode: min
    patience: 3
figure_every_n_epochs: 0  # the report draws the figures
