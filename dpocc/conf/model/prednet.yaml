# PredNet baseline (Lotter et al. 2016), 3 layers (paper, IV-B; paper table: 1.2M parameters).
# Stack sizes (2, 48, 80): 1,232,158 parameters (+2.7%). (2, 64, 64) (1,187,806) is about as
# close; we keep layers 0-1 equal to the double prong's static prong, so the baseline differs
# from it only in the width of the top layer (docs/decisions.md, "PredNet baseline size").
_target_: dpocc.models.PredNet
stack_sizes: [2, 48, 80]
r_stack_sizes: null               # null: ConvLSTM channels = stack sizes
dilation: 1
kernel_size: 3                    # all convolutions 3x3 (authors' code)
channels_last: true               # execution only: NHWC convolutions, same function
return_errors: true
checkpoint: false
# Output head: residual (default) corrects the log-masses of the latest frame and starts as
# persistence, never stuck at zero gradient; paper is the authors' relu/clip projection of the raw
# output, kept for comparison (docs/models.md, "Output head").
output: residual
