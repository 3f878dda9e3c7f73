"""2D robot localization with odometry and GPS (Barrau & Bonnabel 2017, Section IV; the UKF-M benchmark).

The state is a pose (x, y, theta) on SE(2). The input at every tick is the odometry
u = (v_forward, v_lateral, gyro), corrupted by w ~ N(0, diag(odo_std^2)):

    theta_{n+1} = theta_n + (gyro + w_2) dt,    p_{n+1} = p_n + R(theta_n) (v + w_{0:2}) dt,

and a GPS measures the position, y = p + N(0, gps_std^2 I_2), every odo_hz / gps_hz ticks.
The truth drives a circle of radius ``radius`` in ``duration`` seconds on the noise-free inputs;
the filters get the noisy ones and a prior heading off by e ~ N(0, heading_std^2) per run.

The model also gives the hooks of :class:`otm.filtering.iekf.InvariantEKF` for the left-invariant
error chi = hat_chi exp_SE2(xi), xi = (xi_theta, xi_x, xi_y) (the ordering of UKF-M).
"""

from __future__ import annotations

import math

import torch

from otm.filtering.model import Simulation, StateSpaceModel, register_model
from otm.manifolds import SE2
from otm.manifolds.se2 import compose, group_exp, rotation
from otm.manifolds.circle import TWO_PI, angle_diff, wrap_angle


def se2_exp(xi: torch.Tensor) -> torch.Tensor:
    """The SE(2) group exponential of xi = (xi_theta, xi_x, xi_y) (UKF-M's ordering) as a pose (x, y, theta)."""
    return group_exp(torch.cat([xi[..., 1:], xi[..., :1]], -1))


#: the constructor's keywords (also the keys of ``model.params``)
PARAMS = ("duration", "odo_hz", "gps_hz", "gps_std", "odo_std", "radius", "heading_std")
#: the keys of ``model.params`` (angles in degrees; the GPS std is ``model.noise_std``)
CONFIG_PARAMS = ("duration", "odo_hz", "gps_hz", "velocity_std", "yaw_rate_std_deg", "radius", "heading_std_deg")


@register_model("se2_localization")
class SE2Localization(StateSpaceModel):
    """A robot on a circle with odometry at ``odo_hz`` and GPS at ``gps_hz`` (positions), on SE(2)."""

    obs_dim = 2
    input_dim = 3
    dynamic = True
    settings_keys: tuple[str, ...] = ()
    exact_keys: tuple[str, ...] = ()
    error_labels = {"heading": ("heading", "deg", 1.0), "position": ("position", "m", 1.0)}

    def __init__(self, duration: float = 40.0, odo_hz: float = 100, gps_hz: float = 1.0, gps_std: float = 1.0,
                 odo_std=(0.01, 0.01, math.radians(1.0)), radius: float = 5.0,
                 heading_std: float = math.radians(45.0)):
        from otm.settings import check_number, require

        key = lambda name: f"model.params.{name}"  # noqa: E731
        for name, v in (("duration", duration), ("odo_hz", odo_hz), ("gps_hz", gps_hz), ("gps_std", gps_std),
                        ("radius", radius)):
            check_number(key(name), v, positive=True)
        # an upper bound catches a heading std given in degrees (45 for 0.785)
        check_number(key("heading_std"), heading_std, positive=True, high=math.pi,
                     allowed="must be in (0, pi]: radians (45 deg is 0.785)")
        odo = None if isinstance(odo_std, (str, bytes)) or not hasattr(odo_std, "__len__") else list(odo_std)
        odo_ok = odo is not None and len(odo) == 3 and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0 for v in odo)
        require(odo_ok, key("odo_std"), odo_std,
                "must be 3 numbers > 0 (std of v_forward, v_lateral in m/s and of the yaw rate in rad/s)")
        ratio = odo_hz / gps_hz
        require(ratio >= 1 and abs(ratio - round(ratio)) < 1e-9, key("gps_hz"), gps_hz,
                f"odo_hz / gps_hz must be an integer >= 1 (odo_hz={odo_hz!r})")
        self.duration, self.odo_hz, self.gps_hz = float(duration), float(odo_hz), float(gps_hz)
        self.gps_std, self.radius, self.heading_std = float(gps_std), float(radius), float(heading_std)
        self.odo_std = torch.tensor([float(v) for v in odo], dtype=torch.float64)
        self.dt = 1.0 / self.odo_hz
        #: ticks between two GPS measurements
        self.every = int(round(ratio))
        self.noise_std = self.gps_std
        self.manifold = SE2()

    @classmethod
    def from_settings(cls, settings) -> "SE2Localization":
        """From the config: ``model.noise_std`` is the GPS std (m); ``model.params`` the rest, angles in degrees."""
        from otm.settings import require

        params = dict(getattr(settings, "params", None) or {})
        for k in params:
            require(k in CONFIG_PARAMS, f"model.params.{k}", params[k],
                    f"unknown key; allowed: {', '.join(CONFIG_PARAMS)}")
        kw = {k: params[k] for k in ("duration", "odo_hz", "gps_hz", "radius") if k in params}
        vel = params.get("velocity_std", 0.01)
        yaw = params.get("yaw_rate_std_deg", 1.0)
        nums = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in (vel, yaw))
        require(nums, "model.params.velocity_std", vel, "velocity_std and yaw_rate_std_deg must be numbers")
        kw["odo_std"] = (vel, vel, math.radians(yaw))
        if "heading_std_deg" in params:
            h = params["heading_std_deg"]
            require(isinstance(h, (int, float)) and not isinstance(h, bool) and 0 < h <= 180,
                    "model.params.heading_std_deg", h, "must be a number in (0, 180] (degrees)")
            kw["heading_std"] = math.radians(h)
        return cls(gps_std=float(settings.noise_std), **kw)

    @property
    def true_input(self) -> torch.Tensor:
        """The noise-free odometry of the circle (v_forward, 0, gyro), float64 (3,)."""
        return torch.tensor([TWO_PI * self.radius / self.duration, 0.0, TWO_PI / self.duration],
                            dtype=torch.float64)

    # ---- prior and observations -------------------------------------------------------

    def h(self, x):
        return x[..., :2]

    def sample_prior(self, n, generator=None):
        """n poses at the origin with heading ~ N(0, heading_std^2): the law of a filter's initial guess."""
        th = self.heading_std * torch.randn(n, generator=generator, dtype=torch.float64)
        x = torch.zeros(n, 3, dtype=torch.float64)
        x[:, 2] = wrap_angle(th)
        return x.to(torch.get_default_dtype())

    # ---- dynamics ---------------------------------------------------------------------

    def move(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """One noise-free tick for poses x (..., 3) and inputs u broadcasting against them."""
        u = u.to(x.dtype)
        p = x[..., :2] + self.dt * (rotation(x[..., 2]) @ u[..., :2, None]).squeeze(-1)
        th = wrap_angle(x[..., 2:] + self.dt * u[..., 2:])
        return torch.cat([p, th], -1)

    def propagate(self, x, u, generator=None):
        """One tick for x (K, n, 3) (or (K, 3)), u (K, 3): every point draws its own input noise."""
        if x.dim() == u.dim() + 1:
            u = u.unsqueeze(-2)
        w = torch.randn(x.shape, generator=generator, dtype=torch.float64) * self.odo_std
        return self.move(x, u.to(x.dtype) + w.to(x.dtype).to(x.device))

    def simulate(self, runs, steps, generator=None):
        """``runs`` circles from the origin over ``steps`` ticks, the noisy odometry, GPS and the prior."""
        k, dt = int(runs), self.dt
        dtype = torch.get_default_dtype()
        e = self.heading_std * torch.randn(k, generator=generator, dtype=torch.float64)
        noise = torch.randn(k, steps, 3, generator=generator, dtype=torch.float64) * self.odo_std
        obs_ticks = torch.arange(self.every, steps + 1, self.every)
        gps = self.gps_std * torch.randn(k, len(obs_ticks), 2, generator=generator, dtype=torch.float64)

        u_true = self.true_input.expand(k, steps, 3)
        # Closed form of the noise-free recursion: headings are a cumulative sum, and every
        # position step uses the heading before the turn.
        th = torch.cat([torch.zeros(k, 1, dtype=torch.float64), torch.cumsum(u_true[..., 2] * dt, 1)], 1)
        step = dt * (rotation(th[:, :-1]) @ u_true[..., :2, None]).squeeze(-1)
        p = torch.cat([torch.zeros(k, 1, 2, dtype=torch.float64), torch.cumsum(step, 1)], 1)
        truth = torch.cat([p, wrap_angle(th)[..., None]], -1)

        prior_mean = torch.zeros(k, 3, dtype=torch.float64)
        prior_mean[:, 2] = wrap_angle(truth[:, 0, 2] + e)
        prior_cov = torch.zeros(k, 3, 3, dtype=torch.float64)
        prior_cov[:, 0, 0] = self.heading_std ** 2
        return Simulation(truth=truth.to(dtype), inputs=(u_true + noise).to(dtype), obs_ticks=obs_ticks,
                          observations=(truth[:, obs_ticks, :2] + gps).to(dtype),
                          prior_mean=prior_mean.to(dtype), prior_cov=prior_cov.to(dtype))

    def filter_prior(self, sim, n, generator=None):
        """(K, n, 3): each run's prior position, heading ~ N(prior heading, heading_std^2) wrapped."""
        mean = sim.prior_mean.double()
        th = mean[:, 2:3] + self.heading_std * torch.randn(sim.runs, n, generator=generator, dtype=torch.float64)
        x = torch.cat([mean[:, None, :2].expand(-1, n, 2), wrap_angle(th)[..., None]], -1)
        return x.to(sim.prior_mean.dtype)

    # ---- scoring ----------------------------------------------------------------------

    def errors(self, truth, estimate):
        z, x = estimate.point().double(), truth.double()
        head = torch.rad2deg(angle_diff(z[..., 2], x[..., 2]))
        return {"heading": head * head, "position": (z[..., :2] - x[..., :2]).square().sum(-1)}

    # ---- the invariant EKF's hooks (left-invariant error, xi = (xi_theta, xi_x, xi_y)) ---

    def iekf_prior(self, sim: Simulation) -> tuple[torch.Tensor, torch.Tensor]:
        """Each run's prior pose (K, 3) and covariance of xi (K, 3, 3), float64."""
        return sim.prior_mean.double(), sim.prior_cov.double()

    def iekf_transition(self, mean: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(f(mean, u, 0), F, G) for poses (K, 3), inputs (K, 3): the error propagates as xi <- F xi + G w.

        F = I + dt [[0, 0, 0], [J v, -gyro J]] (first order in dt, as in UKF-M), G = dt I.
        """
        u = u.double()
        k = mean.shape[0]
        f = torch.eye(3, dtype=torch.float64).repeat(k, 1, 1)
        f[:, 1, 0] = -u[:, 1] * self.dt
        f[:, 2, 0] = u[:, 0] * self.dt
        f[:, 1, 2] = u[:, 2] * self.dt
        f[:, 2, 1] = -u[:, 2] * self.dt
        g = self.dt * torch.eye(3, dtype=torch.float64).expand(k, 3, 3)
        return self.move(mean, u), f, g

    def iekf_Q(self) -> torch.Tensor:
        """Covariance of the input noise w, (3, 3)."""
        return torch.diag(self.odo_std ** 2)

    def iekf_observation(self, mean: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(h(mean) (K, 2), H (K, 2, 3)) with H = R(theta) [0 I_2]."""
        k = mean.shape[0]
        hmat = torch.zeros(k, 2, 3, dtype=torch.float64)
        hmat[:, :, 1:] = rotation(mean[:, 2])
        return self.h(mean), hmat

    def iekf_R(self) -> torch.Tensor:
        """Covariance of the GPS noise, (2, 2)."""
        return self.gps_std ** 2 * torch.eye(2, dtype=torch.float64)

    def iekf_retract(self, mean: torch.Tensor, xi: torch.Tensor) -> torch.Tensor:
        """The left retraction mean * exp_SE2(xi), (K, 3)."""
        return compose(mean, se2_exp(xi))

    def __repr__(self) -> str:
        return (f"SE2Localization(duration={self.duration}, odo_hz={self.odo_hz}, gps_hz={self.gps_hz}, "
                f"gps_std={self.gps_std}, odo_std={self.odo_std.tolist()}, radius={self.radius}, "
                f"heading_std={self.heading_std})")
