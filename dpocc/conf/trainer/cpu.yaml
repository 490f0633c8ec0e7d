_target_: lightning.pytorch.Trainer
accelerator: cpu
devices: 1
precision: 32-true          # bf16-mixed also runs on CPU (see benchmarks/bench_train.py)
max_epochs: ${stage.max_epochs}
log_every_n_steps: 10
num_sanity_val_steps: 1
use_distributed_sampler: false  # dpocc.data's samplers split work across ranks themselves
gradient_clip_val: null
