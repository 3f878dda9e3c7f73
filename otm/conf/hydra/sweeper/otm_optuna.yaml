# `otm train -m hydra/sweeper=otm_optuna`: tune with optuna (TPE) by the number the task returns,
# minimised: ed_forward_ratio for `otm train`, key_metric for `otm filter`. Needs the sweep extra
# (pip install -e ".[sweep]"). Change the search space on the command line, e.g.
#   otm train -m hydra/sweeper=otm_optuna hydra.sweeper.n_trials=40 'optimizer.lr=tag(log, interval(1e-4, 1e-2))'
# (a swept key given there replaces or adds to `params` below). Every trial is a job folder of the
# sweep, so summary.csv / summary.md list the trials; optimization_results.yaml holds the best one.
defaults:
  - optuna
  - _self_

direction: minimize
n_trials: 20
n_jobs: 1            # trials asked for at a time (run in parallel with hydra/launcher=joblib)
sampler:
  seed: 0
params:
  optimizer.lr: tag(log, interval(1e-4, 3e-3))
  network.width: choice(16, 32, 64)
  optimizer.inner_steps: choice(5, 10, 20)
