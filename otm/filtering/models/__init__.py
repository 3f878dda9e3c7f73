"""The shipped state-space models, one kind a file, each with its ``Settings`` (the ``model.*`` keys).

Importing this package registers every kind in :data:`otm.filtering.MODELS`:

- ``circle_range``: the paper's S1 heading from range readings, static and dynamic;
- ``torus_range``: d independent copies of the dynamic S1 example on T^d;
- ``pose_range``: the paper's SE(2) pose from one range reading;
- ``rotation``: the paper's SO(3) rotation from four noisy entries;
- ``linear_gaussian``: R^d with a closed-form (Kalman) posterior;
- ``se2_localization``: the UKF-M SE(2) benchmark (odometry and GPS);
- ``se2_landmarks``: its robot read by saturating, outlier-prone landmark detections (likelihood-free);
- ``so3_marker``: attitude from a gyro and a two-fold symmetric marker (likelihood-free, two modes).
"""

from otm.filtering.models.circle_range import CircleRangeSensor, CircleRangeSettings
from otm.filtering.models.linear_gaussian import LinearGaussian, LinearGaussianSettings
from otm.filtering.models.pose_range import PoseRangeSensor, PoseRangeSettings
from otm.filtering.models.range_sensor import distance_to_origin, range_reading, wrapped_normal_log_density
from otm.filtering.models.rotation import RotationSensor, RotationSettings
from otm.filtering.models.se2_landmarks import SE2Landmarks, SE2LandmarksSettings
from otm.filtering.models.se2_localization import SE2Localization, SE2LocalizationSettings
from otm.filtering.models.so3_marker import SO3Marker, SO3MarkerSettings
from otm.filtering.models.torus_range import TorusRangeSensor, TorusRangeSettings

__all__ = ["CircleRangeSensor", "CircleRangeSettings", "LinearGaussian", "LinearGaussianSettings", "PoseRangeSensor",
           "PoseRangeSettings", "RotationSensor", "RotationSettings", "SE2Landmarks", "SE2LandmarksSettings",
           "SE2Localization", "SO3Marker", "SO3MarkerSettings", "SE2LocalizationSettings",
           "TorusRangeSensor", "TorusRangeSettings", "distance_to_origin", "range_reading",
           "wrapped_normal_log_density"]
