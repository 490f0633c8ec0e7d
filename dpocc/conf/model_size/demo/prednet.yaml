# @package model
# size=demo of PredNet (paper: (2, 48, 80)).
stack_sizes: [2, 16, 24]
