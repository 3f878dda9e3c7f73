# @package _global_
# The SE(2) robot-localization benchmark of UKF-M (Brossard, Barrau, Bonnabel; after Barrau & Bonnabel
# 2017, Sec. IV): odometry at 100 Hz drives the pose around a circle of radius 5 m in 40 s, GPS
# positions at 1 Hz with std 1 m; the initial heading error is drawn from N(0, (45 deg)^2) in every
# run and given to the filters as their prior. All filters run on the same runs; scored by the RMSE
# of heading (deg) and position (m) over every odometry tick and every run.
defaults:
  - /manifold: se2

model:
  name: se2_localization
  mode: dynamic
  kind: se2_localization
  noise_std: 1.0           # GPS std (m), on each coordinate
  params:
    duration: 40.0         # the true circle takes this long (s)
    odo_hz: 100            # odometry rate (Hz): one tick each
    gps_hz: 1.0            # GPS rate (Hz): a measurement every odo_hz / gps_hz ticks
    velocity_std: 0.01     # odometry noise on each body velocity (m/s)
    yaw_rate_std_deg: 1.0  # odometry noise on the yaw rate (deg/s)
    radius: 5.0            # radius of the true circle (m)
    heading_std_deg: 45.0  # initial heading error std (deg)
filter:
  particles: 1000          # particles of the OT filter, SIR and the EnKF (the README shows 100 and 1000)
  steps: 4000              # odometry ticks: 40 s at 100 Hz
  simulations: 100         # Monte-Carlo runs, every filter on the same ones
  filters: [ot, sir, enkf, iekf]
  u_assumed: {}            # the filters receive the noisy odometry
  obs_per_particle: 10
  iterations_first: 200    # training iterations of the OT filter at the first GPS update
  recentre: true           # the particles move 30 m and contract: standardise the maps on each update's particles
  gaussian_part: true      # the Gaussian OT map in SE(2)'s group chart, plus the network's checked correction
optimizer:
  iterations: 50           # at every later GPS update, warm-started
  batch_size: 64
  ema_decay: 0.0
