# @package model
# size=tiny of PredRNN++ (paper: 32 channels, 5x5 filters).
hidden_channels: 4
kernel_size: 3
