# otm filter: sample posteriors with conditional transport maps (eq. max-min-OT-FPF).
# The model picks its manifold (conf/model/<name>.yaml has `defaults: [/manifold: ...]`).
defaults:
  - model: s1_static
  - network: residual
  - optimizer: adam
  - _self_
  - override hydra/help: otm

seed: 0
title: null            # figure title (the paper experiments name their figure); null: a default
device: cpu            # cpu | cuda (fails at start-up without a GPU) | auto (cuda when available, else cpu)
threads: 1             # torch CPU threads; 1 is fastest for width-32 networks (0: torch default)
compile: auto          # torch.compile the training steps: true | false | auto (runs of >= 2000 iterations)
resume: null           # a run folder to continue: otm filter resume=outputs/2026-12-14/10-00-00
checkpoint_every: 500  # outer iterations between checkpoints in static mode (0: only at the end)

optimizer:
  # outer iterations of one training: the static map, or one time step of the dynamic filter
  iterations: ${model.iterations}
  batch_size: ${model.batch_size}
  ema_decay: ${model.ema_decay}
  # the phi-step uses optimizer.batch_size here: the dynamic filter trains on model.n = 1000
  # particles, and the static maps were measured this way
  phi_batch_size: 0

eval:
  repeats: 5     # independent pairs averaged for each energy-distance noise floor
  mode_radius: 0.5     # geodesic radius around a consistent state that counts as "near" it
  every: 250     # static mode: score the map against the exact posterior every this many iterations (0: end only)

hydra:
  job:
    name: filter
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
      key_metric: key_metric            # what the filter task returns (the optuna sweeper minimises it)
      columns: [ed_sir_ratio, "setups.*.ot_over_sir", train_wall_time_s, wall_time_s]
  help:
    footer: |
      Examples:
        otm filter                                  # S1 heading from one range measurement
        otm filter model=se2_static                 # SE(2) pose from one range measurement
        otm filter model=so3_static model.y='[1,0,0,0.7071]'
        otm filter model=s1_dynamic                 # sequential filter: OT vs EnKF vs SIR
        otm filter model=s1_dynamic model.simulations=2 model.steps=10
        otm filter --cfg job                        # print the composed config
        otm filter resume=outputs/2026-12-14/10-00-00
      Outputs go to outputs/YYYY-MM-DD/HH-MM-SS/ (hydra.run.dir=... to change).
