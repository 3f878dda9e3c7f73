# @package _global_
# Paper Sec. IV "Optimal filtering on SO(3)": R from Y = (R11, R21, R31, R22) + W, Haar prior. Two
# rotations are consistent with each exact observation. Exact reference: importance samples from a
# von Mises-Fisher proposal (otm.filtering.exact.sample_posterior_so3), ESS reported.
defaults:
  - /manifold: so3

model:
  name: so3_static
  mode: static
  kind: rotation
  noise_std: 0.1
  # the paper's example observation h(R) = (1, 0, 0, 1/sqrt 2); null: a true R is drawn and observed
  y: [1.0, 0.0, 0.0, 0.7071067811865476]
  exact:
    n: 200000            # weighted proposals of the exact importance sampler
  plot_components: [[1, 1], [1, 2], [2, 1]]   # (row, column), 0-based: R22, R23, R32 in the paper's 1-based names
filter:
  # train on the prior given a reading near y (the 5% of simulated readings nearest it) and move draws
  # of that localised prior: the map contracts less and need not split the Haar prior in two
  # (docs/filter-accuracy.md: OT 9.2x the floor with the whole prior, 1.9x localised)
  localise: 0.05
optimizer:
  iterations: 8000
  batch_size: 64
  ema_decay: 0.995
