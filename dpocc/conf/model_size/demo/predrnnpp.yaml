# @package model
# size=demo of PredRNN++ (paper: 32 channels, 5x5 filters).
hidden_channels: 8
kernel_size: 3
