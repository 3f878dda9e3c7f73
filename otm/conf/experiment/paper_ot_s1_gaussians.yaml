# @package _global_
# Paper Fig. OT-SO(2), case (a): wrapped standard Gaussians at 0 and pi; half of P turns clockwise,
# half counter-clockwise.  otm train +experiment=paper_ot_s1_gaussians
defaults:
  - override /manifold: s1
  - override /distribution: s1
title: "Fig. OT-SO(2) (a): Gaussians at 0 and pi"
map:
  forward: gradient      # the paper's map T = exp(-grad phi), pinned whatever the default (it is the default)
