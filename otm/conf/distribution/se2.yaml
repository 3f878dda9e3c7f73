# SE(2) (the paper does not state P and Q): poses near (-1, -0.5) heading east (theta = 0)
# move to poses near (1, 0.5) heading north (theta = pi/2): position and heading change together.
# Both are Gaussians in exponential coordinates, scale per coordinate (x, y, theta).
source:
  kind: gaussian
  mean: [-1.0, -0.5, 0.0]
  scale: [0.3, 0.3, 0.3]
target:
  kind: gaussian
  mean: [1.0, 0.5, 1.5707963267948966]
  scale: [0.3, 0.3, 0.3]
