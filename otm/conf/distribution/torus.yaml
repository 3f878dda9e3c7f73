# Torus: wrapped Gaussian around the origin -> uniform.
source:
  kind: gaussian
  mean: 0.0
  scale: 0.5
target:
  kind: uniform
