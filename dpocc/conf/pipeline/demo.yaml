# `make demo`: the paper's chain (generate -> stage 1 -> stage 2 -> evaluate -> report) on the
# embedded simulator at a CPU-sized scale: smaller grid, fewer and shorter segments, fewer epochs,
# smaller networks; the same code paths. Measured time and results: experiments/demo/README.md.
name: demo
out: outputs/demo
data_root: null
generate:
  - grid=demo                      # 32 x 32 cells of 0.75 m (24 m square)
  - source.num_segments=11
  - source.frames_per_segment=100  # 10 s segments: 5 non-overlapping test windows each
  - source.lidar.columns=1024      # fewer LiDAR columns than Waymo's 2650
  - workers=2
  # 6 test segments = 30 test windows, so standard errors stay near or under 10 % of the means.
  - "dataset.split.fractions={train:0.4,val:0.1,test:0.5}"
extra_generate: []
train:
  - experiment=demo
  # Narrower networks than the paper's, same architectures and code paths
  # (dpocc/conf/model_size/demo/): 212,156 / 135,546 / 38,282 / 120,526 parameters for the double
  # prong, MIM, PredRNN++ and PredNet on the 32 x 32 grid, against the paper's 1.9M / 6.9M /
  # 1.6M / 1.2M (README), too slow to train in minutes on 2 CPU cores; SimVP-gSTA and TAU
  # 127,762 and 125,290 (1.75M and 1.70M at the paper's size, docs/models.md).
  - size=demo
  - test_after_fit=false           # the pipeline's evaluation step scores the test split
models: [double_prong, mim, predrnnpp, prednet, simvp, tau]
# Scored on the same test windows by the same metrics, into <out>/baselines/<name>/
# (docs/baselines.md); rows of Table I and dashed curves of Figure 4.
baselines: [persistence, ego_persistence, vacuous, constant_velocity]
# Steps per stage: 60 (2 epochs of 120 windows, batch 4) for every network. (Until 2026-12-18 MIM
# and PredRNN++ got 24, when their steps cost 1.2-1.7x the double prong's; at this size a step
# of each now costs about the same: docs/models.md, "Speed".) Per-model overrides: model: [...].
model_overrides: {}
report:
  sequences: [0, 3]
