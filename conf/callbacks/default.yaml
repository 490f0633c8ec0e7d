checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${run_dir}/checkpoints
  filename: best-epoch{epoch:03d}
  auto_insert_metric_name: false
  monitor: val/mse
  mode: min
  save_top_k: 1
  save_last: true
lr_monitor:
  _target_: lightning.pytorch.callbacks.LearningRateMonitor
  logging_interval: epoch
on_exception:
  # Ctrl-C or a crash saves checkpoints/interrupted.ckpt: resume with ckpt_path=<it>.
  _target_: lightning.pytorch.callbacks.OnExceptionCheckpoint
  dirpath: ${run_dir}/checkpoints
  filename: interrupted
progress:
  _target_: lightning.pytorch.callbacks.RichProgressBar
