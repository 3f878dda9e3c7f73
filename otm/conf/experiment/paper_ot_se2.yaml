# @package _global_
# Paper Fig. OT-SE(2): P and Q as arrows (position + heading) and the flow between them.
# otm train +experiment=paper_ot_se2
defaults:
  - override /manifold: se2
  - override /distribution: se2
title: "Fig. OT-SE(2): poses moving and turning together"
map:
  forward: gradient      # the paper's map T = exp(-grad phi), pinned whatever the default (it is the default)
