# Paper Sec. IV "Optimal filtering on SO(3)": R from Y = (R11, R21, R31, R22) + W, Haar prior. Two
# rotations are consistent with each exact observation. Exact reference: importance samples from a
# von Mises-Fisher proposal (otm.filtering.exact.sample_posterior_so3), ESS reported.
defaults:
  - /manifold@_global_.manifold: so3

name: so3_static
manifold: so3
mode: static
sensor: rotation
noise_std: 0.1
# the paper's example observation h(R) = (1, 0, 0, 1/sqrt 2); null: a true R is drawn and observed
y: [1.0, 0.0, 0.0, 0.7071067811865476]
n: 2000
n_train: 100000       # joint samples; 10^5 (the paper's largest): the posterior is so concentrated that 10^4 leave the map at y_obs under-resolved
iterations: 8000      # 4000 left one mode at 0.39 (seed 0, radius 0.5); 8000: 0.42-0.45 on seeds 0-2
batch_size: 64        # batch of both steps (optimizer.batch_size follows it)
ema_decay: 0.995      # the map uses an exponential average of the weights (optimizer.ema_decay follows it)
exact:
  n: 200000            # weighted proposals of the exact importance sampler
plot_components: [[1, 1], [1, 2], [2, 1]]   # (row, column), 0-based: R22, R23, R32 in the paper's 1-based names
