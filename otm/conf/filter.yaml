# otm filter: sample posteriors with conditional transport maps (eq. max-min-OT-FPF).
# Every key and its default is defined in otm/settings.py (FilterConfig, and each model kind's settings
# next to its class); `otm filter --help` lists them. A model file holds only its model's keys (and picks
# its kind's schema); its filter recipe (filter.*, optimizer.*, data.*) is recipe/<model name>.yaml, when
# there is one.
defaults:
  - filter_schema
  - network: residual
  - optimizer: adam
  - model: s1_static
  - optional recipe: ${model}
  - _self_
  - override hydra/help: otm

hydra:
  job:
    name: filter
    chdir: false
  run:
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}   # otm claims this folder itself, -1, -2, ... when taken (otm/commands/rundir.py)
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}
  callbacks:
    # at the end of a multirun (-m): summary.csv, summary.md, summary.png in the sweep folder
    summary:
      _target_: otm.commands.sweep.SweepSummary
      key_metric: key_metric            # what the filter task returns (the optuna sweeper minimises it)
      columns: [ed_sir_ratio, "setups.*.ot_over_sir", train_wall_time_s, wall_time_s]
  help:
    footer: |
      Examples:
        otm filter                                  # S1 heading from one range measurement
        otm filter model=se2_static                 # SE(2) pose from one range measurement
        otm filter model=so3_static model.y='[1,0,0,0.7071]'
        otm filter model=s1_dynamic                 # sequential filter: OT vs EnKF vs SIR
        otm filter model=s1_dynamic filter.simulations=2 filter.steps=10
        otm filter model=se2_localization filter.particles=100   # UKF-M's SE(2) benchmark, IEKF included
        otm filter model=se2_landmarks filter.simulations=2      # a reading simulator only: OT, EnKF, ABC-SMC
        otm filter --cfg job                        # print the composed config
        otm filter resume=outputs/2026-12-14/10-00-00
      Outputs go to outputs/YYYY-MM-DD/HH-MM-SS/ (hydra.run.dir=... to change).
