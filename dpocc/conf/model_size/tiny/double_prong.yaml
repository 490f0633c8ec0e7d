# @package model
# size=tiny of the double prong (paper: static (2, 48, 96), dynamic (2, 48)).
static_stack_sizes: [2, 8, 16]
dynamic_stack_sizes: [2, 8]
