# `make demo`: the paper's chain (generate -> stage 1 -> stage 2 -> evaluate -> report) on the
# embedded simulator at a CPU-sized scale: smaller grid, fewer and shorter segments, fewer epochs,
# smaller networks; the same code paths. Measured time and results: experiments/demo/README.md.
name: demo
out: outputs/demo
data_root: null
generate:
  - grid=demo                      # 48 x 48 cells of 0.5 m
  - source.num_segments=8
  - source.frames_per_segment=60   # 6 s segments
  - source.lidar.columns=1024      # fewer LiDAR columns than Waymo's 2650
  - workers=2
  - "dataset.split.fractions={train:0.5,val:0.125,test:0.375}"
extra_generate: []
train:
  - experiment=demo
models: [double_prong, mim, predrnnpp, prednet]
# Scored on the same test windows by the same metrics, into <out>/baselines/<name>/
# (docs/baselines.md); rows of Table I and dashed curves of Figure 4.
baselines: [persistence, ego_persistence, vacuous]
# Narrower networks than the paper's (same architectures and code paths): the paper sizes are
# 1.9M / 6.8M / 1.8M / 1.2M parameters (README), too slow to train in minutes on 2 CPU cores.
model_overrides:
  double_prong: ["model.static_stack_sizes=[2,16,32]", "model.dynamic_stack_sizes=[2,16]"]
  mim: [model.hidden_channels=12, model.height=null, model.width=null]
  predrnnpp: [model.hidden_channels=12, model.kernel_size=3]
  prednet: ["model.stack_sizes=[2,16,24]"]
report:
  sequences: [0, 3]
