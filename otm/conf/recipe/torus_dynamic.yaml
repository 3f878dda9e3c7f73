# @package _global_
# The filter recipe of model=torus_dynamic (picked by its name, conf/filter.yaml; docs/scaling-filter.md).
filter:
  particles: 1000
  # the reference: the exact product grid filter for independent angles, the path-Gibbs SMC when they are coupled
  filters: [ot, sir, enkf, "${otm.if_zero:${model.coupling},exact,gibbs_reference}"]
  recentre: true         # the posteriors contract to ~0.2 rad per angle: standardise the maps on each step's particles
  innovation: true       # the networks also read y - h(theta): near the posterior the map is close to linear in it
  fresh_draws: true      # train on fresh prior draws, one reading each: at d = 16 the particles' own pairs
                         # give a target of few distinct states (docs/torus-filter-tuning.md)
  warm_start: false      # fresh networks at every step: a warm-started map keeps carrying mass on the mirror
                         # mode (-theta) after the exact posterior has left it (docs/torus-filter-tuning.md)
  # each step's training iterations, the rule: 300 for every 8 angles begun (d <= 8: 300, d = 16: 600)
  iterations_first: ${otm.per_dims:${model.dim},8,300}
  ed_ticks: [1, 5, 10, 20]
optimizer:
  batch_size: 64
  ema_decay: 0.0
