# @package _global_
# Paper Fig. OT-SO(3): four components of R along the geodesics from P to Q.
# otm train +experiment=paper_ot_so3
defaults:
  - override /manifold: so3
  - override /distribution: so3
title: "Fig. OT-SO(3): components of R along the trajectory"
map:
  forward: gradient      # the paper's map T = exp(-grad phi), pinned whatever the default (it is the default)
