# @package _global_
# Every training value of the paper (docs/decisions.md, "Training"), for a GPU machine. One run
# per model and stage, e.g.
#   python -m dpocc.train experiment=paper model=double_prong stage=one_step
#   python -m dpocc.train experiment=paper model=double_prong stage=recursive init_from=<stage-1 ckpt>
# `make paper` chains all of them.
defaults:
  - override /trainer: gpu
  - override /loss: paper

# Adam; lr 1e-4 in stage 1 (the authors' code; the paper text says 1e-5) and 1e-5 in stage 2
# (docs/decisions.md, "Optimizer and schedule").
paper_lr:
  one_step: 1.0e-4
  recursive: 1.0e-5

stage:
  lr: ${paper_lr.${stage.name}}
  max_epochs: 60          # paper, IV-B: 60 epochs per stage
  sequence_length: 20     # paper, IV-B: 20 frames, 5 input + 15 predicted in stage 2

# Sources: docs/decisions.md, "Optimizer and schedule" and "Validation and test windows".
data:
  batch_size: 16          # the released code's
  samples_per_epoch: 2000 # paper, IV-B: 2000 training windows per epoch
  val_limit: 780          # the first 780 validation windows, as in the released code
  num_workers: 4

loss:
  alpha: 10.0             # paper, IV-B: alpha = 10, chosen on validation
