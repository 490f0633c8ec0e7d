# The CPU demo's grid: 48 x 48 cells of 0.5 m (24 m square), ego at the centre. Coarser than the
# paper's 1/3 m (SPEC section 1: sizes and resolution are configuration) so that a 2-core CPU
# trains all four networks in minutes; 48 is divisible by the networks' downsampling (4).
height: 48
width: 48
resolution: 0.5
