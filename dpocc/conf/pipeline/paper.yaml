# The paper's study on one dataset, for a GPU machine: `make paper`. Its settings and their
# sources: docs/decisions.md, "Sequences and splits" to "Evaluation".
# `make paper DATA=waymo ROOT=<v2 root>` generates from the Waymo Open Dataset instead.
name: paper
out: outputs/paper
data_root: null      # null: generate into <out>/data; a path: use that dataset as it is
generate:            # python -m dpocc.generate overrides
  - grid=paper       # 128 x 128 cells of 1/3 m (docs/decisions.md, "Grid size and resolution")
  - workers=8
# Source settings; `make paper DATA=waymo ROOT=...` replaces them with
# [source=waymo, source.root=<root>]. 1000 simulated segments of 20 s: Waymo-sized, the paper
# used 3061 / 780 / 1071 windows (paper, IV-B).
extra_generate: [source.num_segments=1000]
train:               # python -m dpocc.train overrides, both stages
  - experiment=paper
models: [double_prong, mim, predrnnpp, prednet]
# Scored on the same test windows by the same metrics, into <out>/baselines/<name>/
# (docs/baselines.md); rows of Table I and dashed curves of Figure 4.
baselines: [persistence, ego_persistence, vacuous, constant_velocity]
report:
  sequences: [0, 10, 20]
