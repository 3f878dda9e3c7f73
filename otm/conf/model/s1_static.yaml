# @package _global_
# Paper Sec. IV "Optimal filtering on SO(2)", static: heading theta of a robot in the unit circular
# room from one range measurement Y = h(theta) + W, h = ell cos(theta) + sqrt(1 - ell^2 sin(theta)^2),
# W ~ N(0, noise_std^2), uniform prior. Exact reference: the grid posterior.
defaults:
  - /manifold: s1

model:
  name: s1_static
  mode: static
  kind: circle_range
  ell: 0.5               # distance of the robot from the centre (the paper does not state it)
  noise_std: 0.1         # the paper's W ~ N(0, 1e-2)
  y: null                # the observation; null: a true heading is drawn from the prior (seeded) and observed
  exact:
    n_grid: 2000         # grid points of the exact posterior on [0, 2pi)
filter:
  localise: 0.2          # train on the prior given a reading among the 20% nearest y (docs/filter-accuracy.md)
optimizer:               # this model's training recipe (docs/recipe.md)
  iterations: 3000
  batch_size: 256
  ema_decay: 0.998
