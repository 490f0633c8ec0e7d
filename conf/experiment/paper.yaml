# @package _global_
# Every training value of the paper (SPEC section 6), for a GPU machine. One run per model and
# stage, e.g.
#   python -m dpocc.train experiment=paper model=double_prong stage=one_step
#   python -m dpocc.train experiment=paper model=double_prong stage=recursive init_from=<stage-1 ckpt>
# `make paper` chains all of them.
defaults:
  - override /trainer: gpu
  - override /loss: paper

# SPEC section 6: Adam; lr 1e-4 in stage 1 (the authors' code; the paper text says 1e-5) and 1e-5
# in stage 2.
paper_lr:
  one_step: 1.0e-4
  recursive: 1.0e-5

stage:
  lr: ${paper_lr.${stage.name}}
  max_epochs: 60          # SPEC section 6: 60 epochs per stage
  sequence_length: 20     # SPEC section 4: 20 frames, 5 input + 15 predicted in stage 2

data:
  batch_size: 16          # SPEC section 6 [code]
  samples_per_epoch: 2000 # SPEC section 6: 2000 training windows per epoch
  val_limit: 780          # SPEC section 4: the first 780 validation windows
  num_workers: 4

loss:
  alpha: 10.0             # SPEC section 6: alpha = 10, chosen on validation
