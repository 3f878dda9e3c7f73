# @package _global_
# Paper Fig. OT-FPF-SO(3): histograms of three components of R, the two consistent rotations dashed.
# otm filter +experiment=paper_filter_so3_static
defaults:
  - override /model: so3_static
title: "Fig. OT-FPF-SO(3): the two rotations consistent with y"
filter:
  localise: 1.0         # the paper's map: trained on the whole prior
