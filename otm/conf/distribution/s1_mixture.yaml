# Paper, S1 case (2): uniform P -> equal mixture of wrapped standard Gaussians at 0 and pi.
source:
  kind: uniform
target:
  kind: mixture
  components:
    a: {kind: gaussian, mean: 0.0, scale: 1.0, weight: 0.5}
    b: {kind: gaussian, mean: 3.141592653589793, scale: 1.0, weight: 0.5}
