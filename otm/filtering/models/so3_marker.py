"""Attitude on SO(3) from a gyro and a camera that sees a two-fold symmetric marker: a likelihood-free
model whose posterior has two modes.

The body turns as R_{t+1} = R_t exp([(omega + w) dt]_x); the filters get the gyro's reading
u = omega + e, e ~ N(0, gyro_std^2 I), each tick (the truth turns at omega, constant). Every
``obs_every`` ticks a camera detects a planar marker whose axes are the world's e_1 and e_2, and reports
them in the body frame, s (R^T e_1, R^T e_2) + N(0, noise_std^2 I_6): the marker looks the same after a
half turn about its normal e_3, so the detector cannot tell which way round it is, and s = +-1 at random.
With probability ``miss_prob`` the marker is occluded and the reading is all zeros. The prior is Haar
(the attitude is unknown at the start).

The rotations R and Z R, Z the half turn about e_3, explain every reading alike, and the gyro turns both
the same way (Z R exp(.) = Z (R exp(.))): the posterior keeps two modes, of equal mass, forever. A point
estimate cannot represent it, so the errors are read off the posterior: ``orbit``, the posterior's mean
squared angle to the nearer of the truth's two images (small when the filter holds one or both modes
tightly), and ``balance``, how far the posterior's mass on the truth's own mode is from one half (0 for
the true posterior; 0.5 for a filter that keeps one mode).

Only the simulator is given (no likelihood): SIR refuses it; ot, enkf, abc and abc_smc run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, List

import torch

from otm.checks import check_int, check_number, is_number, require
from otm.filtering.state_space import Simulation, StateSpaceModel, register_model
from otm.manifolds import SO3
from otm.manifolds.so3 import expm_so3, random_rotations, rotation_angle_sq
from otm.settings import ModelSettings, setting

#: the half turn about e_3 that maps the marker onto itself
HALF_TURN = torch.diag(torch.tensor([-1.0, -1.0, 1.0], dtype=torch.float64))
#: the default true body rate (rad/s)
OMEGA = (0.3, -0.2, 0.4)


@dataclass
class SO3MarkerSettings(ModelSettings):
    """``model.kind: so3_marker``: the gyro, the camera and its marker (``model.noise_std``: the camera's)."""

    kind: str = setting("so3_marker", "the registered model class (otm.filtering.MODELS)")
    mode: str = setting("dynamic", "dynamic (the only mode of this kind)")
    noise_std: float = setting(0.1, "std of each entry of the detected marker axes")
    dt: float = setting(0.1, "gyro period (s): one tick each")
    omega: List[Any] = setting(list(OMEGA), "the true body rate (rad/s), 3 numbers")
    gyro_std: float = setting(0.05, "gyro noise std on each axis (rad/s)")
    obs_every: int = setting(5, "ticks between two camera readings")
    miss_prob: float = setting(0.1, "chance that the marker is occluded (the reading is all zeros)")

    modes = ("dynamic",)

    def check(self, prefix: str = "model") -> None:
        super().check(prefix)
        k = lambda name: f"{prefix}.{name}"  # noqa: E731
        check_number(k("dt"), self.dt, positive=True)
        check_number(k("gyro_std"), self.gyro_std, positive=True)
        check_int(k("obs_every"), self.obs_every, 1)
        check_number(k("miss_prob"), self.miss_prob, low=0.0, high=1.0, high_open=True, allowed="must lie in [0, 1)")
        require(isinstance(self.omega, (list, tuple)) and len(self.omega) == 3
                and all(is_number(v) for v in self.omega), k("omega"), self.omega, "3 numbers (rad/s)")


_DEFAULTS = SO3MarkerSettings


@register_model("so3_marker")
class SO3Marker(StateSpaceModel):
    """SO(3) attitude from a gyro and a symmetric marker's detections (no likelihood: ``observe`` only)."""

    Settings = SO3MarkerSettings
    obs_dim = 6
    input_dim = 3
    error_labels = {"orbit": ("orbit error", "deg", math.degrees(1.0)), "balance": ("mode balance error", "", 1.0)}

    def __init__(self, detection_std: float = _DEFAULTS.noise_std, dt: float = _DEFAULTS.dt,
                 omega=OMEGA, gyro_std: float = _DEFAULTS.gyro_std, obs_every: int = _DEFAULTS.obs_every,
                 miss_prob: float = _DEFAULTS.miss_prob):
        if min(detection_std, dt, gyro_std) <= 0 or int(obs_every) < 1 or not 0 <= miss_prob < 1:
            raise ValueError("SO3Marker: detection_std, dt and gyro_std must be > 0, obs_every >= 1, "
                             "miss_prob in [0, 1)")
        self.detection_std, self.dt, self.gyro_std = float(detection_std), float(dt), float(gyro_std)
        self.omega = torch.tensor([float(v) for v in omega], dtype=torch.float64)
        self.obs_every, self.miss_prob = int(obs_every), float(miss_prob)
        self.noise_std = None          # likelihood-free
        self.manifold = SO3()

    @classmethod
    def from_settings(cls, s: SO3MarkerSettings) -> "SO3Marker":
        return cls(detection_std=float(s.noise_std), dt=s.dt, omega=s.omega, gyro_std=s.gyro_std,
                   obs_every=s.obs_every, miss_prob=s.miss_prob)

    def sample_prior(self, n, generator=None):
        return random_rotations(n, generator).to(torch.get_default_dtype())

    def h(self, x):
        """The marker's axes e_1, e_2 in the body frame, (..., 6): the first two rows of R, one readable way round."""
        return x[..., :2, :].reshape(*x.shape[:-2], 6)

    def observe(self, x, generator=None):
        hx = self.h(x)
        lead = hx.shape[:-1]
        u = torch.rand((*lead, 2), generator=generator, dtype=hx.dtype).to(hx.device)
        sign = torch.where(u[..., :1] < 0.5, -1.0, 1.0).to(hx.dtype)
        noise = torch.randn(hx.shape, generator=generator, dtype=hx.dtype).to(hx.device)
        y = sign * hx + self.detection_std * noise
        return torch.where(u[..., 1:] < self.miss_prob, torch.zeros_like(y), y)

    def propagate(self, x, u, generator=None):
        """R exp([(u + w) dt]_x) for x (K, n, 3, 3) (or (K, 3, 3)), u (K, 3): every point its own noise w."""
        lead = x.shape[:-2]
        uu = u.to(x.dtype).reshape(u.shape[0], *([1] * (len(lead) - 1)), 3).expand(*lead, 3)
        w = self.gyro_std * torch.randn((*lead, 3), generator=generator, dtype=torch.float64).to(x.device)
        return x @ expm_so3((uu + w.to(x.dtype)) * self.dt)

    def simulate(self, runs, steps, generator=None):
        """``runs`` Haar starts turning at omega for ``steps`` ticks, the gyro readings and the camera's."""
        k = int(runs)
        r = [random_rotations(k, generator).double()]
        step = expm_so3(self.omega * self.dt)
        for _ in range(steps):      # a loop over time, not particles
            r.append(r[-1] @ step)
        truth = torch.stack(r, 1)
        gyro = self.omega + self.gyro_std * torch.randn(k, steps, 3, generator=generator, dtype=torch.float64)
        ticks = torch.arange(1, steps + 1)[self.obs_every - 1::self.obs_every]
        dtype = torch.get_default_dtype()
        return Simulation(truth=truth.to(dtype), inputs=gyro.to(dtype), obs_ticks=ticks,
                          observations=self.observe(truth[:, ticks], generator).to(dtype))

    def _orbit_sq_angles(self, x: torch.Tensor, truth: torch.Tensor) -> torch.Tensor:
        """Squared angles of x (K, n, 3, 3) to the truth (K, 3, 3) and to its mirror image: (K, n, 2)."""
        t = truth.to(x.dtype)[:, None]
        mirror = HALF_TURN.to(x.dtype) @ t
        return torch.stack([rotation_angle_sq(t.transpose(-1, -2) @ x),
                            rotation_angle_sq(mirror.transpose(-1, -2) @ x)], -1)

    def errors(self, truth, estimate):
        truth = truth.double()

        def nearer_own(x):
            a = self._orbit_sq_angles(x.double(), truth)
            return (a[..., 0] < a[..., 1]).double()

        orbit = estimate.expectation(lambda x: self._orbit_sq_angles(x.double(), truth).amin(-1))
        own = estimate.expectation(nearer_own)
        return {"orbit": orbit.double(), "balance": (own.double() - 0.5).square()}

    def __repr__(self) -> str:
        return (f"SO3Marker(detection_std={self.detection_std}, dt={self.dt}, omega={self.omega.tolist()}, "
                f"gyro_std={self.gyro_std}, obs_every={self.obs_every}, miss_prob={self.miss_prob})")
