# Double-prong network (paper section III-C; docs/decisions.md, "Double prong"). 1,878,716
# parameters (static prong 1,603,198 + dynamic prong 275,518; paper table: 1.8M).
_target_: dpocc.models.DoubleProng
static_stack_sizes: [2, 48, 96]   # static prong, 3 PredNet layers
dynamic_stack_sizes: [2, 48]      # dynamic prong, 2 PredNet layers
static_r_stack_sizes: null        # null: ConvLSTM channels = stack sizes (the authors' code)
dynamic_r_stack_sizes: null
static_dilation: 1
# Paper: "2-dilated convolution in the second layer of the dynamic prong". The released code has no
# dilated variant; ours dilates layer 1's gate and prediction convolutions (docs/decisions.md,
# "Dilation of the dynamic prong"; docs/models.md, "Dilation").
dynamic_dilation: [1, 2]
kernel_size: 3                    # all convolutions 3x3, same padding, with bias (authors' code)
channels_last: true               # execution only: NHWC convolutions, same function
return_errors: true               # PredNet error units in Prediction.errors
checkpoint: false                 # execution only: per-step activation checkpointing
# Output head: residual (default) corrects the log-masses of the latest frame and starts as
# persistence, never stuck at zero gradient; paper is the authors' relu/clip projection of the raw
# output, kept for comparison (docs/models.md, "Output head").
output: residual
# The dynamic prong's own head, when it should differ from output (null: output's).
dynamic_output: null
