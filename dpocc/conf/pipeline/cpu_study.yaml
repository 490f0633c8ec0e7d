# `python -m dpocc.pipeline cpu_study`: Table I on the simulator at the largest scale a 2-core
# CPU trains in at most 3 hours (experiments/cpu_study/README.md: the question, the scale chosen
# from measured step times, the time taken and the reading). Training settings:
# dpocc/conf/experiment/cpu_study.yaml.
name: cpu_study
out: outputs/cpu_study
data_root: null
generate:
  - grid=cpu                       # 48 x 48 cells of 0.5 m (24 m square)
  - source.num_segments=60
  - source.frames_per_segment=100  # 10 s segments: 5 non-overlapping test windows each
  - source.lidar.columns=1024
  - workers=2
  # 33 test segments = 165 test windows: standard errors near 5 % of the means or under.
  - "dataset.split.fractions={train:0.35,val:0.1,test:0.55}"
  # 6 validation segments, windows 1 s apart: 54 windows, every one of them each epoch.
  - dataset.val.stride=10
extra_generate: []
train:
  - experiment=cpu_study
  - size=demo                      # dpocc/conf/model_size/demo/: the widths that fit the time
  - test_after_fit=false           # the pipeline's evaluation step scores the test split
models: [double_prong, mim, predrnnpp, prednet]
baselines: [persistence, ego_persistence, vacuous, constant_velocity]
report:
  sequences: [0, 5]
