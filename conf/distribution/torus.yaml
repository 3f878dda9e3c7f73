# Torus: wrapped Gaussian around the origin -> uniform.
manifold: torus
source:
  kind: gaussian
  mean: 0.0
  scale: 0.5
target:
  kind: uniform
