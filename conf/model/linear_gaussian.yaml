# Euclidean reference: X ~ N(m0, P0) in R^d, Y = H X + W, W ~ N(0, noise_std^2 I). Closed-form
# (Kalman) posterior: the check that the conditional map is right where the answer is known.
defaults:
  - /manifold@_global_.manifold: euclidean

name: linear_gaussian
manifold: euclidean
mode: static
sensor: linear_gaussian
m0: [0.0]              # prior mean (length = manifold.dim)
P0: [[1.0]]            # prior covariance (d x d)
H: [[1.0]]             # observation matrix (m x d)
noise_std: 0.5
y: [1.0]
n: 2000
n_train: 10000
iterations: 2000
batch_size: 64        # batch of both steps (optimizer.batch_size follows it)
ema_decay: 0.995      # the map uses an exponential average of the weights (optimizer.ema_decay follows it)
exact:
  n: 100000            # exact posterior draws (Gaussian)
