# @package _global_
# d independent copies of the paper's dynamic S1 example on the torus T^d (issue: where the OT filter
# wins as the dimension grows). Each angle theta_i + u + xi_i, xi ~ N(0, 0.1^2), read by its own range
# sensor h(theta_i) + w_i, w ~ N(0, 0.1^2), ell = 0.5; uniform prior; u = 0.1 known; 20 steps;
# 10 simulations. The filters see a d-dimensional state and reading; the exact filter is the product
# of d grid filters, so every error is absolute. `otm filter model=torus_dynamic model.dim=8`.
defaults:
  - /manifold: torus

model:
  name: torus_dynamic
  mode: dynamic
  kind: torus_range
  dim: 8                 # d: the number of angles
  ell: 0.5
  noise_std: 0.1         # observation noise std of each reading
  process_std: 0.1       # process noise std of each angle
  u_true: 0.1            # the known velocity, rad per step
  exact:
    n_grid: 2048         # cells per angle of the exact filter
manifold:
  dim: ${model.dim}      # T^d follows model.dim
filter:
  particles: 1000
  filters: [ot, sir, enkf, exact]
  recentre: true         # the posteriors contract to ~0.2 rad per angle: standardise the maps on each step's particles
  innovation: true       # the networks also read y - h(theta): near the posterior the map is close to linear in it
  fresh_draws: true      # train on fresh prior draws, one reading each: at d = 16 the particles' own pairs
                         # give a target of few distinct states (docs/scaling-filter.md)
  warm_start: false      # fresh networks at every step: a warm-started map keeps carrying mass on the mirror
                         # mode (-theta) after the exact posterior has left it (docs/scaling-filter.md)
  # each step's training iterations, the rule: 300 for every 8 angles begun (d <= 8: 300, d = 16: 600)
  iterations_first: ${otm.per_dims:${model.dim},8,300}
  ed_ticks: [1, 5, 10, 20]
optimizer:
  batch_size: 64
  ema_decay: 0.0
