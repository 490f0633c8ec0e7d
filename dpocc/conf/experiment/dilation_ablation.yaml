# @package _global_
# Does the dilated second layer of the dynamic prong help (paper section III-C)? One job per
# dilation of the dynamic prong's two layers, each in its own run directory under multirun/:
#   python -m dpocc.train experiment=dilation_ablation data.root=...
defaults:
  - override /model: double_prong
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      model.dynamic_dilation: "[1,1],[1,2],[1,3]"
