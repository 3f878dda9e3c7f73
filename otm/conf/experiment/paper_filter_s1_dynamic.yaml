# @package _global_
# Paper Fig. OT-FPF-SO2-dynamic: particle trajectories with the truth for known and unknown
# velocity, and MSE against time for EnKF, SIR and OT over 10 simulations.
# otm filter +experiment=paper_filter_s1_dynamic
defaults:
  - override /model: s1_dynamic
title: "Fig. OT-FPF-SO2-dynamic"
filter:
  localise: 1.0         # the paper's filter: each map trained on the particles themselves,
  gaussian_part: false  # by the network alone,
  recentre: false
  train_every: 1        # at every update
  iterations_first: 1000
optimizer:
  iterations: 100
