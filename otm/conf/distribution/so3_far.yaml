# A split case outside the paper: Gaussian at I (scale 0.3) -> Gaussian at the rotation vector
# (2.8, 0, 0) (scale 0.3), near the cut locus at pi: part of the source reaches the target the other
# way round, so the optimal displacement jumps inside the source (docs/accuracy.md).
source:
  kind: gaussian
  mean: [0.0, 0.0, 0.0]
  scale: 0.3
target:
  kind: gaussian
  mean: [2.8, 0.0, 0.0]
  scale: 0.3
