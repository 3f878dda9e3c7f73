# otm train: learn the OT map between two distributions on a manifold (eq. max-min-OT).
defaults:
  - manifold: s1
  - distribution: ${manifold}     # the paper's case for the chosen manifold
  - network: residual
  - optimizer: adam
  - _self_
  - override hydra/help: otm

seed: 0
title: null            # figure title (the paper experiments name their figure); null: a default
device: cpu            # cpu | cuda (fails at start-up without a GPU) | auto (cuda when available, else cpu)
threads: 1             # torch CPU threads; 1 is fastest for width-32 networks (0: torch default)
compile: auto          # torch.compile the training steps: true | false | auto (runs of >= 2000 iterations)
resume: null           # a run folder to continue: otm train resume=outputs/2026-12-14/10-00-00
checkpoint_every: 500  # outer iterations between checkpoints (0: only at the end)

data:
  n_train: 100000      # training samples drawn from each of P and Q (the paper's largest)


eval:
  n: 2000              # fresh samples for the energy distances and costs
  n_exact: 2000        # sample size of the exact LP reference (manifolds without a fast solver)
  n_reference: 1000000 # sample size for a manifold's fast exact solver (S1: circle quantiles)
  repeats: 5           # independent draws averaged for each energy distance and its noise floor
  trajectory_steps: 21

hydra:
  job:
    name: train
    chdir: false
  run:
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}
  callbacks:
    # at the end of a multirun (-m): summary.csv, summary.md, summary.png in the sweep folder (otm/sweep.py)
    summary:
      _target_: otm.sweep.SweepSummary
      key_metric: ed_forward_ratio      # what the train task returns (the optuna sweeper minimises it)
      columns: [ed_backward_ratio, cost_forward_ratio, cost_backward_ratio, map_rms_forward,
                map_rms_backward, train_wall_time_s]   # also in summary.md's main table (patterns)
