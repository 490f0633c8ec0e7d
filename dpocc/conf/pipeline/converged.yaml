# `python -m dpocc.pipeline converged`: every network of the project, both stages, each trained
# until early stopping fires, the double prong and PredNet (the lowest validation MSE of
# experiments/learning_curves/) with 3 seeds; scored with paired errors against the baselines on
# the same test windows. The question, the time taken and the answer:
# experiments/converged/README.md. Training settings: dpocc/conf/experiment/converged.yaml.
name: converged
out: outputs/converged
data_root: null
generate:
  - grid=demo                      # 32 x 32 cells of 0.75 m (24 m square), as the demo
  - source.num_segments=30
  - source.frames_per_segment=100  # 10 s segments: 5 non-overlapping test windows each
  - source.lidar.columns=1024
  - workers=2
  # 4 training segments, 3 validation segments (81 windows), 23 test segments (115 windows).
  # Chosen by three tries of the double prong: with 3 training segments (71 windows) stage 1
  # stopped improving after 319 steps; with 7 (252 windows) it was still improving 2 % per
  # epoch after 17 epochs (544 steps, 14 minutes), with 16 (680 windows) 1 % after 22: networks
  # trained until they stop improving on those would not fit the study's 170 minutes.
  - "dataset.split.fractions={train:0.12,val:0.1,test:0.78}"
  - dataset.val.stride=3           # about 80 validation windows, every one each epoch
extra_generate: []
train:
  - experiment=converged
  - size=demo                      # dpocc/conf/model_size/demo/
  - test_after_fit=false           # the pipeline's evaluation step scores the test split
# Longest first, so that the two parallel slots end together.
models: [double_prong, mim, predrnnpp, prednet, tau, simvp]
seeds:
  double_prong: [0, 1, 2]
  prednet: [0, 1, 2]
jobs: 2
baselines: [persistence, ego_persistence, vacuous, constant_velocity]
report:
  sequences: [0, 5]
