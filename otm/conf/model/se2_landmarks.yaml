# SE(2) localization without a likelihood: UKF-M's robot (odometry at 100 Hz, a circle of radius 5 m in
# 40 s, the heading prior N(0, (45 deg)^2)) read once a second by a ray-cast sensor that reports each
# landmark in the robot's frame, saturated at max_range along its bearing, with N(0, 0.2^2) noise and a
# 10% chance of a spurious return. The model only simulates readings: SIR refuses it; ot, enkf, abc and
# abc_smc run. Its filter recipe: conf/recipe/se2_landmarks.yaml.
defaults:
  - se2_landmarks_schema
  - _self_

name: se2_landmarks
noise_std: 0.2           # std of each detection (m), on each coordinate of the robot's frame
duration: 40.0           # the true circle takes this long (s)
odo_hz: 100.0            # odometry rate (Hz): one tick each
gps_hz: 1.0              # detection rate (Hz)
velocity_std: 0.01       # odometry noise on each body velocity (m/s)
yaw_rate_std_deg: 1.0    # odometry noise on the yaw rate (deg/s)
radius: 5.0              # radius of the true circle (m)
heading_std_deg: 45.0    # initial heading error std (deg)
landmarks: [[5.0, 5.0], [-5.0, 5.0]]
max_range: 6.0           # detections saturate past this range (m)
outlier_prob: 0.1        # chance of a spurious return, uniform on the sensor's disc
