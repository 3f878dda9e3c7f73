# @package _global_
# Paper Sec. IV "Optimal filtering on SE(2)": pose z = (x, y, theta) of the robot from one range
# measurement along its heading to the wall of the unit room; prior x ~ U[x_low, x_high], y = 0,
# theta ~ U[0, 2pi). Exact reference: the grid posterior over (x, theta).
defaults:
  - /manifold: se2

model:
  name: se2_static
  mode: static
  kind: pose_range
  noise_std: 0.1
  x_low: -1.0
  x_high: 1.0
  y: null                # the observation; null: a true pose is drawn from the prior (seeded) and observed
  exact:
    nx: 400              # grid cells in x
    ntheta: 720          # grid points in theta
optimizer:
  iterations: 4000
  batch_size: 64
  ema_decay: 0.995
