# @package model
# size=demo of MIM (paper: 32 channels on a fixed 128 x 128 grid): its per-cell weights follow
# the dataset's grid (null: the grid of data.root).
hidden_channels: 8
height: null
width: null
