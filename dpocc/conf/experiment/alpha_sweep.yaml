# @package _global_
# How much weight should the full-eOGM term get? The paper picked alpha = 10 on validation
# (paper, IV-B). One job per value, each in its own run directory under multirun/:
#   python -m dpocc.train experiment=alpha_sweep data.root=...
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      loss.alpha: 1,10,100
