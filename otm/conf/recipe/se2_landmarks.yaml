# @package _global_
# The filter recipe of model=se2_landmarks (picked by its name, conf/filter.yaml): se2_localization's OT
# filter settings, and the likelihood-free baselines (the EnKF on simulated readings, ABC-SMC, and the
# OT filter's own localised prior alone, abc). The robust gate of its Gaussian part (spurious returns)
# was picked on the tuning seeds: docs/tuning-se2-landmarks.md.
filter:
  particles: 1000
  steps: 4000              # odometry ticks: 40 s at 100 Hz
  simulations: 20
  filters: [ot, enkf, abc_smc]
  u_assumed: {}            # the filters receive the noisy odometry
  obs_per_particle: 10
  iterations_first: 200
  recentre: true
  gaussian_part: true
  gate: 1.5
optimizer:
  iterations: 50
  batch_size: 64
  ema_decay: 0.0
