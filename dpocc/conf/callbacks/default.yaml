summary:
  # The layer table Lightning prints at the start, without its FLOPs column (always 0 here).
  _target_: dpocc.quiet.ParameterSummary
  max_depth: 1
checkpoint:
  # The best epoch by val/mse (the test split is scored with it).
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${run_dir}/checkpoints
  filename: best-epoch{epoch:03d}
  auto_insert_metric_name: false
  monitor: val/mse
  mode: min
  save_top_k: 1
  save_last: false          # Lightning 2.6 rewrites "last" only when a new best is saved: see `last`
  enable_version_counter: false
last:
  # checkpoints/last.ckpt, rewritten at the end of every epoch: what resume= starts from after a
  # crash or a kill.
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${run_dir}/checkpoints
  filename: last
  monitor: null
  save_top_k: 1
  every_n_epochs: 1
  enable_version_counter: false
lr_monitor:
  _target_: lightning.pytorch.callbacks.LearningRateMonitor
  logging_interval: epoch
interrupt:
  # Ctrl-C or SIGTERM: the running step finishes, checkpoints/interrupted.ckpt is written, and
  # training stops. Resume with resume=<run dir>.
  _target_: dpocc.resume.StopOnSignal
  dirpath: ${run_dir}/checkpoints
  filename: interrupted
progress:
  _target_: lightning.pytorch.callbacks.RichProgressBar
