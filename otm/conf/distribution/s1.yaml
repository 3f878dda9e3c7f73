# Paper, S1 case (1): standard Gaussians wrapped modulo 2pi, centred at 0 (P) and pi (Q).
# Optimal transport splits P: half moves clockwise, half counter-clockwise.
source:
  kind: gaussian
  mean: 0.0
  scale: 1.0
target:
  kind: gaussian
  mean: 3.141592653589793
  scale: 1.0
