# @package _global_
# Paper Fig. OT-FPF-SE2-static: prior / posterior poses, prior / posterior predictive of Y.
# otm filter +experiment=paper_filter_se2_static
defaults:
  - override /model: se2_static
title: "Fig. OT-FPF-SE2-static: pose from one range reading"
