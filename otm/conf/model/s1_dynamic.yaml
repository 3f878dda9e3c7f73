# @package _global_
# Paper Sec. IV "Optimal filtering on SO(2)", dynamic: theta_{t+1} = theta_t + u + xi_t,
# xi_t ~ N(0, process_std^2), Y_t = h(theta_t) + W_t. The sequential OT filter (Al-Jarrah et al. 2023)
# against EnKF and SIR on the same truth and observations; MSE of f(theta) = d_S1(theta, 0),
# averaged over filter.simulations independent runs, for each setup in filter.u_assumed.
defaults:
  - /manifold: s1

model:
  name: s1_dynamic
  mode: dynamic
  kind: circle_range
  ell: 0.5
  noise_std: 0.1         # observation noise std (paper: variance 1e-2)
  process_std: 0.1       # process noise std (paper: variance 1e-2)
  u_true: 0.1            # the true heading velocity, rad per step (the paper does not state it)
  y: null                # must be null: every simulation draws its own truth and observations
filter:
  particles: 1000        # particles of each filter (the OT map trains on them at every step)
  localise: 0.2          # train each step's map on prior draws whose reading is among the 20% nearest y (docs/filter-seeds.md)
  u_assumed:             # the velocity the filters assume, one setup per entry (all run, same truths)
    known: ${model.u_true}
    unknown: 0.0
optimizer:
  iterations: 100        # training iterations at every later step (filter.iterations_first at the first)
  batch_size: 64
  ema_decay: 0.0         # no weight averaging: over a short warm-started step it would lag the fit
