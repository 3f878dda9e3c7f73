# R^n: N(0, 1) -> N(2, 0.5^2) per coordinate; the OT map is affine, z -> 2 + 0.5 z.
source:
  kind: gaussian
  mean: 0.0
  scale: 1.0
target:
  kind: gaussian
  mean: 2.0
  scale: 0.5
