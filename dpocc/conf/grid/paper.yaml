# The paper's eOGM grid: 128 x 128 cells of 1/3 m (about 42.7 m square), ego at the centre; the
# centre of cell i lies at -21.1667 + i/3 m; arrays are [row = y, col = x]. Sources:
# docs/decisions.md, "Grid size and resolution" and "Vehicle frame and cell indexing".
height: 128
width: 128
resolution: 0.3333333333333333
