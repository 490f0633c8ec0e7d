# @package _global_
# A few steps of everything, for smoke tests: python -m dpocc.train debug=fast
data:
  batch_size: 2
  samples_per_epoch: 4
  num_workers: 0
stage:
  max_epochs: 1
trainer:
  limit_val_batches: 2
  limit_test_batches: 2
  log_every_n_steps: 1
  num_sanity_val_steps: 0
