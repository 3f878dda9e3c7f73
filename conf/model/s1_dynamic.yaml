# Paper Sec. IV "Optimal filtering on SO(2)", dynamic: theta_{t+1} = theta_t + u + xi_t,
# xi_t ~ N(0, process_std^2), Y_t = h(theta_t) + W_t. The sequential OT filter (Al-Jarrah et al. 2023)
# against EnKF and SIR on the same truth and observations; MSE of f(theta) = d_S1(theta, 0),
# averaged over `simulations` independent runs, for each setup in u_filter.
defaults:
  - /manifold@_global_.manifold: s1

name: s1_dynamic
manifold: s1
mode: dynamic
sensor: circle_range
ell: 0.5
noise_std: 0.1         # observation noise std (paper: variance 1e-2)
process_std: 0.1       # process noise std (paper: variance 1e-2)
u_true: 0.1            # the true heading velocity, rad per step (the paper does not state it)
u_filter:              # the velocity the filters assume, one setup per entry (all run, same truths)
  known: ${model.u_true}
  unknown: 0.0
y: null                # must be null: every simulation draws its own truth and observations
steps: 20              # time steps per simulation
simulations: 10        # independent simulations averaged for the MSE (the paper's 10)
n: 1000                # particles of each filter (the OT map trains on them at every step)
iterations_first: 1000 # training iterations at the first step (from fresh networks)
iterations: 100        # training iterations at every later step (optimizer.iterations follows it)
batch_size: 64        # batch of both steps (optimizer.batch_size follows it)
lr_warm: 2.0e-4        # Adam's learning rate at the warm-started steps (the first uses optimizer.lr); measured
obs_per_particle: 30   # simulated observations per particle in each step's training pairs; measured
ema_decay: 0.0        # no weight averaging: over a short warm-started step it would lag the fit
warm_start: true       # later steps start from the previous step's networks (false: fresh, iterations_first)
