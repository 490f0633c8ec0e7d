# PredRNN++ baseline (Wang et al. 2018) reduced to 3 layers (paper section IV-B; 1.8M parameters in
# the paper's table). 3 Causal LSTM layers of 32 channels, 5x5 filters, full resolution, GHU between
# layers 1 and 2: 1,632,546 parameters as released (-9.3%), 1,778,594 with the printed equations
# (-1.2%). size=demo (hidden 8, 3x3): 38,282 released, 41,002 printed.
_target_: dpocc.models.PredRNNpp
n_layers: 3                       # paper: baselines reduced to 3 layers
hidden_channels: 32               # docs/decisions.md, "Recurrent baselines"
kernel_size: 5                    # docs/decisions.md, "Recurrent baselines"
# released: the authors' released equations (output gate reads H_{t-1}, g' does not read M, 1x1
# convolution over [C, M]); paper: the printed equations. docs/models.md, "PredRNN++".
variant: released
channels_last: true               # execution only: NHWC convolutions, same function
# Execution only: recompute each step in the backward pass. At batch 4 x 20 x 128 x 128 the stored
# activations of a full-resolution PredRNN++ exceed 10 GB (docs/models.md, "Memory").
checkpoint: true
# Output head: residual (default) corrects the log-masses of the latest frame and starts as
# persistence, never stuck at zero gradient; paper is the authors' relu/clip projection of the raw
# output, kept for comparison (docs/models.md, "Output head").
output: residual
