# `make demo`: the paper's chain (generate -> stage 1 -> stage 2 -> evaluate -> report) on the
# embedded simulator at a CPU-sized scale: smaller grid, fewer and shorter segments, fewer epochs,
# smaller networks; the same code paths. Measured time and results: experiments/demo/README.md.
name: demo
out: outputs/demo
data_root: null
generate:
  - grid=small                     # 64 x 64 cells of 1/3 m
  - source.num_segments=8
  - source.frames_per_segment=60   # 6 s segments
  - source.lidar.columns=1024      # fewer LiDAR columns than Waymo's 2650
  - workers=2
  - dataset.split.fractions={train:0.5,val:0.125,test:0.375}
extra_generate: []
train:
  - experiment=demo
models: [double_prong, mim, predrnnpp, prednet]
report:
  sequences: [0, 3]
