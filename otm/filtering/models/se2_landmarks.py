"""SE(2) localization from landmark detections that saturate and have outliers: a likelihood-free model.

The robot, its odometry and its prior are :class:`~otm.filtering.models.se2_localization.SE2Localization`'s
(a circle of radius 5 m in 40 s at 100 Hz, the heading prior N(0, (45 deg)^2)). Instead of a GPS, every
``odo_hz / gps_hz`` ticks a ray-cast sensor reports each landmark's position in the robot's frame,
R(theta)^T (l - p), as a range-finder does:

- past ``max_range`` the beam saturates: the reading is the point at ``max_range`` along the landmark's
  bearing (a landmark out of range reads as "at least that far");
- each detection has noise N(0, noise_std^2 I_2);
- with probability ``outlier_prob`` a detection is a spurious return, uniform on the sensor's disc.

The model gives the simulator (``observe``) and no likelihood: SIR and the references refuse it, and
the OT filter, the EnKF (on simulated readings), ``abc`` and ``abc_smc`` run. Its noiseless reading h
(the saturated detections) is there for the OT filter's innovation input; the IEKF has no Jacobians
for the saturation, so it refuses the model too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, List

import torch

from otm.checks import check_number, is_number, require
from otm.filtering.models.se2_localization import SE2Localization, SE2LocalizationSettings
from otm.filtering.state_space import register_model
from otm.manifolds.circle import TWO_PI
from otm.manifolds.se2 import rotation
from otm.settings import setting


#: the default landmarks (m): left and right of the true circle's centre (0, 5)
LANDMARKS = ((5.0, 5.0), (-5.0, 5.0))


@dataclass
class SE2LandmarksSettings(SE2LocalizationSettings):
    """``model.kind: se2_landmarks``: :class:`SE2LocalizationSettings`' run and odometry, with landmark
    detections for readings (``model.noise_std``: the detections' std)."""

    kind: str = setting("se2_landmarks", "the registered model class (otm.filtering.MODELS)")
    noise_std: float = setting(0.2, "std (m) of each detection, on each coordinate of the robot's frame")
    gps_hz: float = setting(1.0, "detection rate (Hz): a reading every odo_hz / gps_hz ticks")
    # List[Any]: OmegaConf would refuse [[1, 2]] (ints) under List[List[float]]; check() types them
    landmarks: List[Any] = setting([list(p) for p in LANDMARKS], "the landmarks' positions (m), "
                                                                          "a list of [x, y]")
    max_range: float = setting(6.0, "range (m) past which a detection saturates at that range, along its "
                                    "bearing")
    outlier_prob: float = setting(0.1, "chance that a detection is a spurious return, uniform on the disc of "
                                       "radius max_range")

    def check(self, prefix: str = "model") -> None:
        super().check(prefix)
        key = f"{prefix}.landmarks"
        lm = self.landmarks
        require(isinstance(lm, (list, tuple)) and len(lm) >= 1 and all(
            isinstance(p, (list, tuple)) and len(p) == 2 and all(is_number(v) and math.isfinite(v) for v in p)
            for p in lm), key, lm, "a non-empty list of [x, y] positions")
        check_number(f"{prefix}.max_range", self.max_range, positive=True)
        check_number(f"{prefix}.outlier_prob", self.outlier_prob, low=0.0, high=1.0, high_open=True,
                     allowed="must lie in [0, 1)")


_DEFAULTS = SE2LandmarksSettings


@register_model("se2_landmarks")
class SE2Landmarks(SE2Localization):
    """:class:`SE2Localization` read by saturating, outlier-prone landmark detections (no likelihood)."""

    Settings = SE2LandmarksSettings
    # the saturation and the outliers have no Jacobians: the invariant EKF does not apply
    iekf_observation = None
    iekf_R = None

    def __init__(self, landmarks=LANDMARKS, detection_std: float = _DEFAULTS.noise_std,
                 max_range: float = _DEFAULTS.max_range, outlier_prob: float = _DEFAULTS.outlier_prob, **kwargs):
        super().__init__(**kwargs)
        self.landmarks = torch.tensor([[float(a), float(b)] for a, b in landmarks], dtype=torch.float64)
        if self.landmarks.dim() != 2 or self.landmarks.shape[1] != 2 or not len(self.landmarks):
            raise ValueError("SE2Landmarks: landmarks must be a non-empty list of [x, y]")
        if min(detection_std, max_range) <= 0 or not 0 <= outlier_prob < 1:
            raise ValueError("SE2Landmarks: detection_std and max_range must be > 0, outlier_prob in [0, 1)")
        self.detection_std, self.max_range, self.outlier_prob = float(detection_std), float(max_range), float(outlier_prob)
        self.obs_dim = 2 * len(self.landmarks)
        self.noise_std = None        # likelihood-free: readings come from observe alone

    @classmethod
    def from_settings(cls, s: SE2LandmarksSettings) -> "SE2Landmarks":
        return cls(landmarks=s.landmarks, detection_std=float(s.noise_std), max_range=s.max_range,
                   outlier_prob=s.outlier_prob, duration=s.duration, odo_hz=s.odo_hz, gps_hz=s.gps_hz,
                   odo_std=(s.velocity_std, s.velocity_std, math.radians(s.yaw_rate_std_deg)), radius=s.radius,
                   heading_std=math.radians(s.heading_std_deg))

    def h(self, x):
        """Every landmark in the robot's frame, saturated at max_range: (..., 2 L)."""
        lm = self.landmarks.to(x.device, x.dtype)
        rel = (lm - x[..., None, :2]).unsqueeze(-1)                                   # (..., L, 2, 1)
        body = (rotation(x[..., 2]).transpose(-1, -2)[..., None, :, :] @ rel).squeeze(-1)
        r = body.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        return (body * (self.max_range / r).clamp_max(1.0)).flatten(-2)

    def observe(self, x, generator=None):
        hx = self.h(x)
        shape = (*hx.shape[:-1], len(self.landmarks))
        noise = torch.randn(hx.shape, generator=generator, dtype=hx.dtype).to(hx.device)
        u = torch.rand((*shape, 3), generator=generator, dtype=hx.dtype).to(hx.device)
        radius = self.max_range * u[..., 1].sqrt()
        spurious = torch.stack([radius * torch.cos(TWO_PI * u[..., 2]), radius * torch.sin(TWO_PI * u[..., 2])], -1)
        out = (hx + self.detection_std * noise).reshape(*shape, 2)
        out = torch.where((u[..., :1] < self.outlier_prob), spurious, out)
        return out.flatten(-2)

    def simulate(self, runs, steps, generator=None):
        """:meth:`SE2Localization.simulate`'s runs, read by the detections instead of the GPS."""
        sim = super().simulate(runs, steps, generator)
        sim.observations = self.observe(sim.truth[:, sim.obs_ticks].double(), generator).to(sim.truth.dtype)
        return sim

    def __repr__(self) -> str:
        return (f"SE2Landmarks(landmarks={self.landmarks.tolist()}, detection_std={self.detection_std}, "
                f"max_range={self.max_range}, outlier_prob={self.outlier_prob}, duration={self.duration}, "
                f"odo_hz={self.odo_hz}, gps_hz={self.gps_hz})")
