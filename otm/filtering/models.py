"""State-space models of the paper's filtering examples (Section IV: filtering on S1, SE(2), SO(3)).

Every observation model maps a batch of points in the manifold's native
representation to a ``(..., m)`` tensor ``h(x)`` and adds independent Gaussian
noise of standard deviation ``noise_std`` to each of the ``m`` components:
``Y = h(X) + W``, ``W ~ N(0, noise_std^2 I_m)``. Each is registered by its ``kind``
(:func:`otm.filtering.model.register_model`), with its exact reference posterior.
"""

from __future__ import annotations

import math

import torch

from otm.filtering.exact import (consistent_rotations, grid_posterior_s1, grid_posterior_se2,
                                 sample_posterior_so3)
from otm.filtering.model import Simulation, StateSpaceModel, register_model, weighted_sampler
from otm.manifolds import SE2, SO3, Circle, Euclidean, Torus
from otm.manifolds.circle import TWO_PI, angle_diff, wrap_angle
from otm.manifolds.so3 import random_rotations
from otm.settings import require

#: the paper's observation noise: W ~ N(0, 1e-2), i.e. standard deviation 0.1
PAPER_NOISE_STD = 0.1


#: the base class of the paper's models (kept as a name for the observation-model API)
ObservationModel = StateSpaceModel


def _number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _matrix(value, key: str, shape: tuple[int | None, int | None]) -> torch.Tensor:
    ok = isinstance(value, (list, tuple)) and len(value) > 0 and all(
        isinstance(r, (list, tuple)) and len(r) == len(value[0]) and all(_number(v) for v in r) for r in value)
    require(ok, key, value, "must be a matrix: a list of equally long lists of numbers")
    t = torch.tensor(value, dtype=torch.float64)
    for i, n in enumerate(shape):
        require(n is None or t.shape[i] == n, key, value, f"must have shape ({shape[0]}, {shape[1]})")
    return t


def _s1_jitter(n_grid: int):
    def jitter(z, g):
        return wrap_angle(z + (torch.rand(z.shape, generator=g, dtype=z.dtype) - 0.5) * TWO_PI / n_grid)
    return jitter


def _se2_jitter(dx: float, ntheta: int):
    def jitter(z, g):
        u = torch.rand(z.shape[0], 2, generator=g, dtype=z.dtype) - 0.5
        return torch.stack([z[:, 0] + u[:, 0] * dx, z[:, 1], wrap_angle(z[:, 2] + u[:, 1] * TWO_PI / ntheta)], -1)
    return jitter


def distance_to_origin(theta: torch.Tensor) -> torch.Tensor:
    """f(theta) = d_S1(theta, 0), the paper's function of the state in the dynamic example."""
    return angle_diff(theta.double(), torch.zeros((), dtype=torch.float64)).abs()


def range_reading(theta: torch.Tensor, ell: float) -> torch.Tensor:
    """h(theta) = ell cos(theta) + sqrt(1 - ell^2 sin(theta)^2), elementwise: the wall's distance along theta."""
    s = torch.sin(theta)
    return ell * torch.cos(theta) + torch.sqrt(1.0 - ell ** 2 * s * s)


def wrapped_normal_log_density(offsets: torch.Tensor, mean: torch.Tensor, std: float, terms: int = 3) -> torch.Tensor:
    """log of the wrapped normal density WN(mean, std^2) at angles ``offsets``, broadcast: the sum over the
    2 ``terms`` + 1 images nearest the wrapped difference (exact to round-off for std below ~2)."""
    k = torch.arange(-terms, terms + 1, dtype=torch.float64, device=offsets.device)
    diff = angle_diff(offsets.double(), mean.double())                   # in (-pi, pi]: exactly periodic
    z = (diff[..., None] + TWO_PI * k) / std
    return torch.logsumexp(-0.5 * z * z, -1) - math.log(std * math.sqrt(2.0 * math.pi))


class _RangeSensorAngles:
    """What the paper's dynamic S1 example and its d-fold product share: one range reading and one
    random walk theta_t = theta_{t-1} + u + xi per angle, and the exact filter's hooks
    (:class:`otm.filtering.grid.ProductGridFilter`)."""

    ell: float
    noise_std: float
    process_std: float
    u_true: float

    @staticmethod
    def check_walk_settings(ms, k, dynamic: bool) -> None:
        """Range checks of ``ell`` and, for the dynamics, ``process_std`` and ``u_true``."""
        from otm.settings import check_number
        check_number(k("ell"), ms.ell, low=0.0, high=1.0, high_open=True,
                     allowed="must lie in [0, 1) (the robot is inside the unit room)")
        if dynamic:
            check_number(k("process_std"), ms.process_std, positive=True)
            check_number(k("u_true"), ms.u_true)

    def propagate(self, x, u, generator=None):
        u = torch.as_tensor(0.0 if u is None else u, dtype=x.dtype, device=x.device)
        if u.dim():  # (K, 1): the same velocity for every particle and angle of run k
            u = u.reshape(u.shape[0], *([1] * (x.dim() - 1)))
        xi = torch.randn(x.shape, generator=generator, dtype=x.dtype, device=x.device)
        return wrap_angle(x + u + self.process_std * xi)

    def simulate(self, runs, steps, generator=None):
        theta = [self.sample_prior(runs, generator)]
        u = torch.full((runs, 1), self.u_true)
        for _ in range(steps):  # a loop over time, not particles
            theta.append(self.propagate(theta[-1], u, generator))
        truth = torch.stack(theta, 1)                                       # (K, T + 1, *point)
        return Simulation(truth=truth, inputs=torch.full((runs, steps, 1), self.u_true),
                          obs_ticks=torch.arange(1, steps + 1), observations=self.observe(truth[:, 1:], generator))

    def grid_step_log_density(self, offsets, u):
        drift = torch.zeros(1, 1, dtype=torch.float64) if u is None else u.double().reshape(-1, 1)
        return wrapped_normal_log_density(offsets[None], drift, self.process_std)

    def grid_log_likelihood(self, y, angles):
        hx = range_reading(angles.double(), self.ell)                         # (G,)
        r = (y.double().reshape(y.shape[0], -1)[..., None] - hx) / self.noise_std
        return -0.5 * r * r


@register_model("circle_range")
class CircleRangeSensor(_RangeSensorAngles, StateSpaceModel):
    """Robot in the unit circular room at distance ``ell`` from the centre, state = heading theta on S1.

    h(theta) = ell cos(theta) + sqrt(1 - ell^2 sin(theta)^2): the distance to the wall
    along the heading, with the robot at position (-ell, 0) (so theta = 0 faces the far
    wall: h(0) = 1 + ell, h(pi) = 1 - ell). The paper does not state ell; the default
    0.5 is our choice. Prior: uniform on [0, 2pi). Noise variance 1e-2 (std 0.1).

    Dynamics (the paper's dynamic example): theta_t = theta_{t-1} + u + xi_t,
    xi_t ~ N(0, process_std^2); the truth moves with ``u_true``, the filters receive u as
    their input (the known velocity, or an assumed one). Scored by the squared error of the
    filter's estimate of f(theta) = d(theta, 0).
    """

    obs_dim = 1
    input_dim = 1
    manifold_name = "s1"
    settings_keys = ("ell", "process_std", "u_true")
    exact_keys = ("n_grid",)
    dynamic = True
    error_labels = {"f": ("d(theta, 0)", "rad", 1.0)}

    def __init__(self, ell: float = 0.5, noise_std: float = PAPER_NOISE_STD,
                 process_std: float = PAPER_NOISE_STD, u_true: float = 0.0):
        if not 0.0 <= ell < 1.0:
            raise ValueError(f"ell must lie in [0, 1) (inside the unit room), got {ell}")
        self.ell, self.noise_std = float(ell), float(noise_std)
        self.process_std, self.u_true = float(process_std), float(u_true)
        self.manifold = Circle()

    @classmethod
    def check_settings(cls, ms, k, dim=None) -> None:
        cls.check_walk_settings(ms, k, ms.mode == "dynamic")

    @classmethod
    def from_settings(cls, ms):
        dyn = ms.mode == "dynamic"
        return cls(ell=float(ms.ell), noise_std=float(ms.noise_std),
                   process_std=float(ms.process_std) if dyn else PAPER_NOISE_STD,
                   u_true=float(ms.u_true) if dyn else 0.0)

    grid_angles = 1

    def grid_points(self, theta):
        return theta[..., 0]

    def errors(self, truth, estimate):
        return {"f": (estimate.expectation(distance_to_origin) - distance_to_origin(truth)) ** 2}

    def reference_posterior(self, y, sizes, generator=None):
        pts, w = grid_posterior_s1(self, y, sizes["n_grid"])
        return pts, w, weighted_sampler(pts, w, _s1_jitter(sizes["n_grid"])), {}

    def consistent_states(self, y):
        if float(y[0]) > 0 and self.ell > 0:
            return self.consistent_angles(float(y[0])).double()
        return None

    def h(self, x):
        return range_reading(x, self.ell).unsqueeze(-1)

    def sample_prior(self, n, generator=None):
        return TWO_PI * torch.rand(n, generator=generator)

    def consistent_angles(self, y: float) -> torch.Tensor:
        """The two headings theta with h(theta) = y (symmetric about 0: +-theta*), for |y| in [1-ell, 1+ell].

        Solves (y - ell cos t)^2 = 1 - ell^2 sin^2 t, i.e. cos t = (y^2 + ell^2 - 1) / (2 ell y).
        """
        c = (y * y + self.ell ** 2 - 1.0) / (2.0 * self.ell * y)
        t = math.acos(max(-1.0, min(1.0, c)))
        return torch.tensor([t, TWO_PI - t])

    def __repr__(self):
        return f"CircleRangeSensor(ell={self.ell}, noise_std={self.noise_std})"


@register_model("torus_range")
class TorusRangeSensor(_RangeSensorAngles, StateSpaceModel):
    """d independent copies of the paper's dynamic S1 example: the state theta on T^d, each angle
    theta_i its own random walk theta_i + u + xi_i (the same known u) and its own range reading
    h(theta_i) + w_i (:class:`CircleRangeSensor`'s h). The filters see a d-dimensional state and
    reading and are not told that they factorise; the exact filter
    (:class:`~otm.filtering.grid.ProductGridFilter`) is, through the grid hooks. Scored by the squared
    error of the estimate of f(theta) = mean_i d_S1(theta_i, 0). At d = 1 the truths and readings are
    those of the S1 example with the same seed.
    """

    input_dim = 1
    manifold_name = "torus"
    settings_keys = ("ell", "process_std", "u_true", "dim")
    exact_keys = ("n_grid",)
    dynamic = True
    error_labels = {"f": ("mean_i d(theta_i, 0)", "rad", 1.0)}

    def __init__(self, dim: int = 8, ell: float = 0.5, noise_std: float = PAPER_NOISE_STD,
                 process_std: float = PAPER_NOISE_STD, u_true: float = 0.1):
        if not 0.0 <= ell < 1.0:
            raise ValueError(f"ell must lie in [0, 1) (inside the unit room), got {ell}")
        self.dim = self.obs_dim = self.grid_angles = int(dim)
        self.ell, self.noise_std = float(ell), float(noise_std)
        self.process_std, self.u_true = float(process_std), float(u_true)
        self.manifold = Torus(self.dim)

    @classmethod
    def check_settings(cls, ms, k, dim=None) -> None:
        from otm.settings import check_int
        check_int(k("dim"), ms.dim, 1)
        require(dim is None or dim == ms.dim, k("dim"), ms.dim,
                f"must equal manifold.dim={dim} (the state is on T^model.dim; leave manifold.dim to follow it)")
        cls.check_walk_settings(ms, k, True)

    @classmethod
    def from_settings(cls, ms):
        return cls(dim=int(ms.dim), ell=float(ms.ell), noise_std=float(ms.noise_std),
                   process_std=float(ms.process_std), u_true=float(ms.u_true))

    def sample_prior(self, n, generator=None):
        return TWO_PI * torch.rand(n, self.dim, generator=generator)

    def h(self, x):
        return range_reading(x, self.ell)

    @staticmethod
    def f(theta: torch.Tensor) -> torch.Tensor:
        """mean_i d_S1(theta_i, 0) of points (..., d): (...)."""
        return distance_to_origin(theta).mean(-1)

    def errors(self, truth, estimate):
        return {"f": (estimate.expectation(self.f) - self.f(truth)) ** 2}

    def grid_points(self, theta):
        return theta

    def __repr__(self):
        return f"TorusRangeSensor(dim={self.dim}, ell={self.ell}, noise_std={self.noise_std})"


@register_model("pose_range")
class PoseRangeSensor(StateSpaceModel):
    """Robot pose z = (x, y, theta) in SE(2) inside the unit circular room; distance to the wall along theta.

    h(z) = t > 0 with |p + t d| = 1, p = (x, y), d = (cos theta, sin theta):
    t = -(p.d) + sqrt((p.d)^2 - |p|^2 + 1). Prior (the paper's): x ~ U[-1, 1],
    y = 0, theta ~ U[0, 2pi). With p = (-ell, 0) this is :class:`CircleRangeSensor`.
    """

    obs_dim = 1
    manifold_name = "se2"
    settings_keys = ("x_low", "x_high")
    exact_keys = ("nx", "ntheta")

    def __init__(self, noise_std: float = PAPER_NOISE_STD, x_low: float = -1.0, x_high: float = 1.0):
        self.noise_std, self.x_low, self.x_high = float(noise_std), float(x_low), float(x_high)
        self.manifold = SE2()

    @classmethod
    def check_settings(cls, ms, k, dim=None) -> None:
        from otm.settings import check_number
        check_number(k("x_low"), ms.x_low)
        check_number(k("x_high"), ms.x_high)
        require(-1.0 <= ms.x_low < ms.x_high <= 1.0, k("x_high"), ms.x_high,
                f"need -1 <= x_low={ms.x_low} < x_high <= 1 (inside the room)")

    @classmethod
    def from_settings(cls, ms):
        return cls(noise_std=float(ms.noise_std), x_low=float(ms.x_low), x_high=float(ms.x_high))

    def reference_posterior(self, y, sizes, generator=None):
        pts, w = grid_posterior_se2(self, y, sizes["nx"], sizes["ntheta"], self.x_low, self.x_high)
        dx = (self.x_high - self.x_low) / sizes["nx"]
        return pts, w, weighted_sampler(pts, w, _se2_jitter(dx, sizes["ntheta"])), {}

    def h(self, x):
        p = x[..., :2]
        d = torch.stack([torch.cos(x[..., 2]), torch.sin(x[..., 2])], dim=-1)
        pd = (p * d).sum(-1)
        disc = (pd * pd - (p * p).sum(-1) + 1.0).clamp_min(0.0)
        return (-pd + torch.sqrt(disc)).unsqueeze(-1)

    def sample_prior(self, n, generator=None):
        u = torch.rand(n, 2, generator=generator)
        xs = self.x_low + (self.x_high - self.x_low) * u[:, 0]
        return torch.stack([xs, torch.zeros_like(xs), TWO_PI * u[:, 1]], dim=-1)


@register_model("rotation")
class RotationSensor(StateSpaceModel):
    """SO(3) with h(R) = (R11, R21, R31, R22) plus N(0, 1e-2) noise on each entry; Haar prior.

    Degenerate on purpose: the first column and R22 fix R only up to a reflection of the
    angle about the first column, so two rotations are consistent with each exact y.
    """

    obs_dim = 4
    manifold_name = "so3"
    settings_keys = ("plot_components",)
    exact_keys = ("n",)

    def __init__(self, noise_std: float = PAPER_NOISE_STD):
        self.noise_std = float(noise_std)
        self.manifold = SO3()

    @classmethod
    def from_settings(cls, ms):
        return cls(noise_std=float(ms.noise_std))

    def reference_posterior(self, y, sizes, generator=None):
        pts, w, ess = sample_posterior_so3(self, y, sizes["n"], generator)
        return pts, w, weighted_sampler(pts, w), {"exact_ess": ess, "exact_proposals": sizes["n"]}

    def consistent_states(self, y):
        return consistent_rotations(y)

    def h(self, x):
        return torch.stack([x[..., 0, 0], x[..., 1, 0], x[..., 2, 0], x[..., 1, 1]], dim=-1)

    def sample_prior(self, n, generator=None):
        return random_rotations(n, generator)

    @staticmethod
    def paper_rotations() -> torch.Tensor:
        """The paper's two rotations consistent with h(R) = (1, 0, 0, 1/sqrt 2): shape (2, 3, 3)."""
        r = 1.0 / math.sqrt(2.0)
        return torch.tensor([[[1.0, 0.0, 0.0], [0.0, r, -s * r], [0.0, s * r, r]] for s in (1.0, -1.0)])


@register_model("linear_gaussian")
class LinearGaussian(StateSpaceModel):
    """Euclidean reference model: X ~ N(m0, P0) in R^d, Y = H X + W, W ~ N(0, noise_std^2 I_m).

    Points are ``(n, d)`` (the :class:`Euclidean` manifold); :meth:`kalman_posterior`
    gives the exact Gaussian posterior for tests.
    """

    def __init__(self, m0=(0.0,), P0=((1.0,),), H=((1.0,),), noise_std: float = 0.5):
        self.m0 = torch.as_tensor(m0, dtype=torch.float64).reshape(-1)
        d = self.m0.numel()
        self.P0 = torch.as_tensor(P0, dtype=torch.float64).reshape(d, d)
        self.H = torch.as_tensor(H, dtype=torch.float64).reshape(-1, d)
        self.obs_dim = self.H.shape[0]
        self.noise_std = float(noise_std)
        self.manifold = Euclidean(d)
        self._chol = torch.linalg.cholesky(self.P0)

    manifold_name = "euclidean"
    settings_keys = ("m0", "P0", "H")
    exact_keys = ("n",)

    @classmethod
    def check_settings(cls, ms, k, dim: int | None = None) -> None:
        m0 = ms.m0
        n = len(m0) if isinstance(m0, (list, tuple)) else 0
        require(n > 0 and all(_number(v) for v in m0) and (dim is None or n == dim), k("m0"), m0,
                f"must be a list of {dim if dim is not None else 'd'} numbers (manifold.dim={dim})")
        p0 = _matrix(ms.P0, k("P0"), (n, n))
        require(bool(torch.allclose(p0, p0.T)) and bool((torch.linalg.eigvalsh(p0) > 0).all()), k("P0"),
                ms.P0, "must be symmetric positive definite")
        _matrix(ms.H, k("H"), (None, n))

    @classmethod
    def from_settings(cls, ms):
        return cls(m0=list(ms.m0), P0=ms.P0, H=ms.H, noise_std=float(ms.noise_std))

    def reference_posterior(self, y, sizes, generator=None):
        mean, cov = self.kalman_posterior(y)
        chol = torch.linalg.cholesky(cov)
        pts = mean + torch.randn(sizes["n"], mean.numel(), generator=generator, dtype=torch.float64) @ chol.T
        w = torch.full((sizes["n"],), 1.0 / sizes["n"], dtype=torch.float64)
        return pts, w, weighted_sampler(pts, w), {"exact_mean": mean.tolist(), "exact_cov": cov.tolist()}

    def summary(self, points):
        return {"mean": points.double().mean(0).tolist(), "cov": torch.atleast_2d(torch.cov(points.double().T)).tolist()}

    def h(self, x):
        return x @ self.H.to(x).T

    def sample_prior(self, n, generator=None):
        e = torch.randn(n, self.m0.numel(), generator=generator, dtype=torch.float64)
        return (self.m0 + e @ self._chol.T).to(torch.get_default_dtype())

    def kalman_posterior(self, y) -> tuple[torch.Tensor, torch.Tensor]:
        """Exact posterior mean (d,) and covariance (d, d) given one observation y (m,), in float64."""
        y = torch.as_tensor(y, dtype=torch.float64).reshape(self.obs_dim)
        S = self.H @ self.P0 @ self.H.T + self.noise_std ** 2 * torch.eye(self.obs_dim, dtype=torch.float64)
        K = torch.linalg.solve(S, self.H @ self.P0).T
        mean = self.m0 + K @ (y - self.H @ self.m0)
        cov = self.P0 - K @ self.H @ self.P0
        return mean, 0.5 * (cov + cov.T)
