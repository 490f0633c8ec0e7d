# The CPU demo's grid: 32 x 32 cells of 0.75 m (24 m square), ego at the centre. Coarser than the
# paper's 1/3 m so that a 2-core CPU trains all four networks in minutes (a training step costs
# about the number of cells); 32 is divisible by the networks' downsampling (4).
height: 32
width: 32
resolution: 0.75
