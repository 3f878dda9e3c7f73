# @package _global_
# Paper Fig. OT-SO(2), case (b): uniform -> equal mixture of wrapped Gaussians at 0 and pi.
# otm train +experiment=paper_ot_s1_mixture
defaults:
  - override /manifold: s1
  - override /distribution: s1_mixture
title: "Fig. OT-SO(2) (b): uniform to a two-mode mixture"
map:
  forward: gradient      # the paper's map T = exp(-grad phi), pinned whatever the default (it is the default)
