# Paper Sec. IV "Optimal filtering on SO(2)", static: heading theta of a robot in the unit circular
# room from one range measurement Y = h(theta) + W, h = ell cos(theta) + sqrt(1 - ell^2 sin(theta)^2),
# W ~ N(0, noise_std^2), uniform prior. Exact reference: the grid posterior.
defaults:
  - /manifold@_global_.manifold: s1

name: s1_static
manifold: s1           # must match manifold.name
mode: static
sensor: circle_range
ell: 0.5               # distance of the robot from the centre (the paper does not state it)
noise_std: 0.1         # the paper's W ~ N(0, 1e-2)
y: null                # the observation; null: a true heading is drawn from the prior (seeded) and observed
n: 2000                # prior particles mapped to the posterior (and weighted by SIR)
n_train: 100000       # joint samples (x, y) the conditional map is trained on (the paper's largest; 10^4 measured worse)
iterations: 3000       # outer (phi) iterations of the training (optimizer.iterations follows it)
batch_size: 256       # batch of both steps (optimizer.batch_size follows it); 64: ED/floor 3.01 (1.74-5.33), 256: 2.51 (1.72-3.15), seeds 0-4
ema_decay: 0.998      # exponential average of the weights for the map (optimizer.ema_decay follows it); 0.995: final/best ED up to 2.02, see README
exact:
  n_grid: 2000         # grid points of the exact posterior on [0, 2pi)
