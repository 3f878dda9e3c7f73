"""State-space models of the paper's filtering examples (Sections IV, filtering on S1, SE(2), SO(3)).

Every observation model maps a batch of points in the manifold's native
representation to a ``(n, m)`` tensor ``h(x)`` and adds independent Gaussian
noise of standard deviation ``noise_std`` to each of the ``m`` components:
``Y = h(X) + W``, ``W ~ N(0, noise_std^2 I_m)``.
"""

from __future__ import annotations

import math

import torch

from otm.manifolds import SE2, SO3, Circle, Euclidean, Manifold
from otm.manifolds.circle import TWO_PI, wrap_angle
from otm.manifolds.so3 import random_rotations

#: the paper's observation noise: W ~ N(0, 1e-2), i.e. standard deviation 0.1
PAPER_NOISE_STD = 0.1


class ObservationModel:
    """Y = h(X) + W with Gaussian W; subclasses define ``manifold``, ``obs_dim``, ``h`` and the prior."""

    manifold: Manifold
    obs_dim: int = 1
    noise_std: float = PAPER_NOISE_STD

    def h(self, x: torch.Tensor) -> torch.Tensor:
        """Noise-free observation, shape ``(n, obs_dim)``."""
        raise NotImplementedError

    def sample_prior(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """n samples of the prior P_X in native representation."""
        raise NotImplementedError

    def observe(self, x: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """Noisy observations h(x) + W, shape ``(n, obs_dim)``."""
        hx = self.h(x)
        noise = torch.randn(hx.shape, generator=generator, dtype=hx.dtype, device=hx.device)
        return hx + self.noise_std * noise

    def log_likelihood(self, y: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """log p(y | x) (normalised Gaussian), y of shape (m,) or (n, m) broadcast against x; returns (n,)."""
        hx = self.h(x)
        y = torch.as_tensor(y, dtype=hx.dtype, device=hx.device).reshape(-1, self.obs_dim)
        r = (y - hx) / self.noise_std
        const = self.obs_dim * (math.log(self.noise_std) + 0.5 * math.log(2.0 * math.pi))
        return -0.5 * (r * r).sum(-1) - const

    def __repr__(self) -> str:
        return f"{type(self).__name__}(obs_dim={self.obs_dim}, noise_std={self.noise_std})"


class CircleRangeSensor(ObservationModel):
    """Robot in the unit circular room at distance ``ell`` from the centre, state = heading theta on S1.

    h(theta) = ell cos(theta) + sqrt(1 - ell^2 sin(theta)^2): the distance to the wall
    along the heading, with the robot at position (-ell, 0) (so theta = 0 faces the far
    wall: h(0) = 1 + ell, h(pi) = 1 - ell). The paper does not state ell; the default
    0.5 is our choice. Prior: uniform on [0, 2pi). Noise variance 1e-2 (std 0.1).
    """

    obs_dim = 1

    def __init__(self, ell: float = 0.5, noise_std: float = PAPER_NOISE_STD):
        if not 0.0 <= ell < 1.0:
            raise ValueError(f"ell must lie in [0, 1) (inside the unit room), got {ell}")
        self.ell, self.noise_std = float(ell), float(noise_std)
        self.manifold = Circle()

    def h(self, x):
        s = torch.sin(x)
        return (self.ell * torch.cos(x) + torch.sqrt(1.0 - self.ell ** 2 * s * s)).unsqueeze(-1)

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


class PoseRangeSensor(ObservationModel):
    """Robot pose z = (x, y, theta) in SE(2) inside the unit circular room; distance to the wall along theta.

    h(z) = t > 0 with |p + t d| = 1, p = (x, y), d = (cos theta, sin theta):
    t = -(p.d) + sqrt((p.d)^2 - |p|^2 + 1). Prior (the paper's): x ~ U[-1, 1],
    y = 0, theta ~ U[0, 2pi). With p = (-ell, 0) this is :class:`CircleRangeSensor`.
    """

    obs_dim = 1

    def __init__(self, noise_std: float = PAPER_NOISE_STD, x_low: float = -1.0, x_high: float = 1.0):
        self.noise_std, self.x_low, self.x_high = float(noise_std), float(x_low), float(x_high)
        self.manifold = SE2()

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


class RotationSensor(ObservationModel):
    """SO(3) with h(R) = (R11, R21, R31, R22) plus N(0, 1e-2) noise on each entry; Haar prior.

    Degenerate on purpose: the first column and R22 fix R only up to a reflection of the
    angle about the first column, so two rotations are consistent with each exact y.
    """

    obs_dim = 4

    def __init__(self, noise_std: float = PAPER_NOISE_STD):
        self.noise_std = float(noise_std)
        self.manifold = SO3()

    def h(self, x):
        return torch.stack([x[..., 0, 0], x[..., 1, 0], x[..., 2, 0], x[..., 1, 1]], dim=-1)

    def sample_prior(self, n, generator=None):
        return random_rotations(n, generator)

    @staticmethod
    def paper_rotations() -> torch.Tensor:
        """The paper's two rotations consistent with h(R) = (1, 0, 0, 1/sqrt 2): shape (2, 3, 3)."""
        r = 1.0 / math.sqrt(2.0)
        return torch.tensor([[[1.0, 0.0, 0.0], [0.0, r, -s * r], [0.0, s * r, r]] for s in (1.0, -1.0)])


class LinearGaussian(ObservationModel):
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


class CircleDynamics:
    """theta_{t+1} = theta_t + u + xi_t, xi_t ~ N(0, process_std^2); the paper's process_std = 0.1."""

    def __init__(self, u: float = 0.0, process_std: float = PAPER_NOISE_STD):
        self.u, self.process_std = float(u), float(process_std)
        self.manifold = Circle()

    def propagate(self, x: torch.Tensor, generator: torch.Generator | None = None,
                  u: float | None = None) -> torch.Tensor:
        """One step for every particle (angles (n,)); u defaults to the model's velocity."""
        u = self.u if u is None else float(u)
        xi = torch.randn(x.shape, generator=generator, dtype=x.dtype, device=x.device)
        return wrap_angle(x + u + self.process_std * xi)

    def simulate(self, theta0: float, steps: int, sensor: ObservationModel,
                 generator: torch.Generator | None = None, u: float | None = None):
        """A true trajectory theta_1..theta_steps (steps,) and observations Y_t = h(theta_t) + W_t (steps, m)."""
        theta = torch.empty(steps)
        x = torch.tensor([float(theta0)])
        for t in range(steps):  # a loop over time, not particles
            x = self.propagate(x, generator, u)
            theta[t] = x[0]
        return theta, sensor.observe(theta, generator)

    def __repr__(self):
        return f"CircleDynamics(u={self.u}, process_std={self.process_std})"
