# @package model
# size=tiny of MIM (paper: 32 channels on a fixed 128 x 128 grid): its per-cell weights follow
# the dataset's grid (null: the grid of data.root).
hidden_channels: 4
height: null
width: null
# No per-step recomputation at this size: it cost MIM 1.5x per training step at batch 4 on the
# 48 x 48 grid and its activations fit easily (docs/decisions.md, "Memory of the recurrent
# baselines").
checkpoint: false
