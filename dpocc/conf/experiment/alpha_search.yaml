# @package _global_
# Search alpha with Optuna instead of trying three values (experiment=alpha_sweep): 20 trials,
# alpha on a log scale in [0.1, 100], on the validation metric `objective` names (val/mse).
#   python -m dpocc.train experiment=alpha_search data.root=...
# The study lives in multirun/alpha_search/optuna.db: the same command again resumes it, and
# hydra.sweeper.n_trials=40 extends it. Results: multirun/alpha_search/{trials.csv,best.yaml}.
# Needs the search extra (pip install 'dpocc[search]'); docs/cluster.md.
defaults:
  - override /hydra/sweeper: optuna

hydra:
  mode: MULTIRUN
  sweep:
    dir: multirun/alpha_search
  sweeper:
    study_name: alpha
    n_trials: 20
    params:
      loss.alpha: tag(log, interval(0.1, 100))
