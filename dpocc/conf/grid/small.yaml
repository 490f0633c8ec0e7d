# A CPU-demo grid: 64 x 64 cells of 1/3 m (about 21.3 m square). Sizes and resolution are
# configuration (docs/decisions.md, "Grid size and resolution"); the resolution keeps the
# paper's 1/3 m.
height: 64
width: 64
resolution: 0.3333333333333333
