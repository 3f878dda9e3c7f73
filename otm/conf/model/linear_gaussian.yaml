# @package _global_
# Euclidean reference: X ~ N(m0, P0) in R^d, Y = H X + W, W ~ N(0, noise_std^2 I). Closed-form
# (Kalman) posterior: the check that the conditional map is right where the answer is known.
defaults:
  - /manifold: euclidean

model:
  name: linear_gaussian
  mode: static
  kind: linear_gaussian
  m0: [0.0]              # prior mean (length = manifold.dim)
  P0: [[1.0]]            # prior covariance (d x d)
  H: [[1.0]]             # observation matrix (m x d)
  noise_std: 0.5
  y: [1.0]
  exact:
    n: 100000            # exact posterior draws (Gaussian)
filter:
  particles: 2000
data:
  n_train: 10000
optimizer:
  iterations: 2000
  batch_size: 64
  ema_decay: 0.995
