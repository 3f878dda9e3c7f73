# @package _global_
# Paper Fig. OT-FPF-SO2-static: the room, robot and ray; prior / exact / OT / SIR posteriors.
# otm filter +experiment=paper_filter_s1_static
defaults:
  - override /model: s1_static
title: "Fig. OT-FPF-SO2-static: heading from one range reading"
filter:
  localise: 1.0         # the paper's map: trained on the whole prior
