# The CPU study's grid (experiments/cpu_study/): 48 x 48 cells of 0.5 m (24 m square), ego at
# the centre. Twice the cells of the demo's grid at a finer resolution, the largest that trains
# all four networks in both stages within the study's 3 hours on 2 CPU cores (a training step
# costs about the number of cells; measured in experiments/cpu_study/README.md). 48 is divisible
# by the networks' downsampling (4).
height: 48
width: 48
resolution: 0.5
