# @package model
# size=demo of PredRNN++ (paper: 32 channels, 5x5 filters).
hidden_channels: 8
kernel_size: 3
# No per-step recomputation at this size: it cost MIM 1.5x per training step at batch 4 on the
# 48 x 48 grid and its activations fit easily (docs/decisions.md, "Memory of the recurrent
# baselines").
checkpoint: false
