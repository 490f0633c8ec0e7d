# @package model
# size=tiny of PredNet (paper: (2, 48, 80)).
stack_sizes: [2, 8, 16]
