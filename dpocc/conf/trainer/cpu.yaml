_target_: lightning.pytorch.Trainer
accelerator: cpu
devices: 1
# auto: bf16-mixed where the CPU has AMX or AVX-512 BF16, 32-true elsewhere (dpocc/precision.py);
# or any Lightning value (32-true, bf16-mixed, ...).
precision: auto
max_epochs: ${stage.max_epochs}
log_every_n_steps: 10
num_sanity_val_steps: 1
use_distributed_sampler: false  # dpocc.data's samplers split work across ranks themselves
gradient_clip_val: null
