# Your own samples, on any manifold: one point per row (S1: the angle in [0, 2pi); SE(2): x, y, theta;
# SO(3): the 9 entries of R, row-major), in .npy, .npz or .csv. Draws resample the rows.
#   otm train manifold=so3 distribution=files distribution.source.path=p.npy distribution.target.path=q.csv
source:
  kind: samples
  path: null
target:
  kind: samples
  path: null
