# @package _global_
# The filter recipe of model=so3_marker (picked by its name, conf/filter.yaml): the likelihood-free filters,
# and the OT filter trained as on the torus (another posterior of several modes).
filter:
  particles: 1000
  steps: 50                # 5 s at 10 Hz: 10 camera readings
  simulations: 10
  filters: [ot, enkf, abc_smc]
  u_assumed: {}            # the filters receive the noisy gyro
  fresh_draws: true        # each update's map trains on fresh draws of its prior, one reading each
  warm_start: false        # fresh networks each update: a warm start keeps mass on a mode the posterior left
  iterations_first: 1000   # tuning seed 0, 4 runs: orbit 41 deg against 84 at 300 (docs/likelihood-free-so3.md)
optimizer:
  batch_size: 64
  ema_decay: 0.0
