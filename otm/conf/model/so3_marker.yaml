# Attitude on SO(3) from a gyro at 10 Hz and a camera (every 5 ticks) that detects a planar marker with a
# two-fold symmetry: it reports the marker's axes in the body frame up to a random sign, with N(0, 0.1^2)
# noise, and misses the marker 10% of the time. Haar prior. The posterior keeps two modes (R and its half
# turn about the marker's normal) of equal mass; the errors are read off the posterior (orbit, balance).
# Likelihood-free: SIR refuses it. Its filter recipe: conf/recipe/so3_marker.yaml.
defaults:
  - so3_marker_schema
  - _self_

name: so3_marker
noise_std: 0.1           # std of each entry of the detected marker axes
dt: 0.1                  # gyro period (s)
omega: [0.3, -0.2, 0.4]  # the true body rate (rad/s)
gyro_std: 0.05           # gyro noise (rad/s), each axis
obs_every: 5             # ticks between camera readings
miss_prob: 0.1           # chance the marker is occluded (reading all zeros)
