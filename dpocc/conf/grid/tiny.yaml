# A test grid: 32 x 32 cells of 1/3 m (about 10.7 m square). Sizes are configuration
# (docs/decisions.md, "Grid size and resolution").
height: 32
width: 32
resolution: 0.3333333333333333
