# @package _global_
# The filter recipe of model=se2_localization (picked by its name, conf/filter.yaml; docs/localization.md).
filter:
  particles: 1000          # particles of the OT filter, SIR and the EnKF (the README shows 100 and 1000)
  steps: 4000              # odometry ticks: 40 s at 100 Hz
  simulations: 100         # Monte-Carlo runs, every filter on the same ones
  filters: [ot, sir, enkf, iekf]
  u_assumed: {}            # the filters receive the noisy odometry
  obs_per_particle: 10
  iterations_first: 40     # training iterations of the OT filter at the first GPS update
  train_every: 5           # amortised: the networks train at GPS updates 1, 6, 11, ...; the others reuse them (docs/update-cost.md)
  recentre: true           # the particles move 30 m and contract: standardise the maps on each update's particles
  gaussian_part: true      # the Gaussian OT map in SE(2)'s group chart, plus the network's checked correction
optimizer:
  iterations: 10           # at every later training update, warm-started
  batch_size: 64
  ema_decay: 0.0
