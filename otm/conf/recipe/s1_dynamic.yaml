# @package _global_
# The filter recipe of model=s1_dynamic (picked by its name, conf/filter.yaml).
filter:
  particles: 1000        # particles of each filter (the OT map trains on them at every step)
  localise: 0.2          # train each step's map on prior draws whose reading is among the 20% nearest y (docs/filter-seeds.md)
  u_assumed:             # the velocity the filters assume, one setup per entry (all run, same truths)
    known: ${model.u_true}
    unknown: 0.0
  gaussian_part: true    # the Gaussian OT map in the chart at every update, plus the network's checked correction
  recentre: true         # standardise the maps on each update's particles, so a trained correction carries over
  train_every: 5         # amortised: the networks train at updates 1, 6, 11, ...; the others reuse them (docs/update-cost.md)
  iterations_first: 100  # training iterations at the first update
optimizer:
  iterations: 20         # training iterations at every later training update, warm-started
  batch_size: 64
  ema_decay: 0.0         # no weight averaging: over a short warm-started step it would lag the fit
