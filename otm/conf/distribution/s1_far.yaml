# A split case outside the paper: wrapped N(0, 0.3^2) -> wrapped N(2.7, 0.6^2). The optimal map sends
# the source's far tail the short way round, past pi, so neighbouring source points part at the split:
# -grad phi must jump there. The exact map is the circle's quantile map (docs/accuracy.md).
source:
  kind: gaussian
  mean: 0.0
  scale: 0.3
target:
  kind: gaussian
  mean: 2.7
  scale: 0.6
