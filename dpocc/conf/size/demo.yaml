# `make demo`'s widths: the same architectures, narrower, to train in minutes on a 2-core CPU
# (experiments/demo/README.md). The widths of each network:
# dpocc/conf/model_size/demo/<model>.yaml.
name: demo
