"""d independent copies of the paper's dynamic S1 example on the torus T^d."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from otm.checks import check_int, check_number
from otm.filtering.models.range_sensor import (PAPER_NOISE_STD, RangeWalk, RangeWalkSettings, distance_to_origin,
                                               range_reading, wrapped_normal_log_density)
from otm.filtering.state_space import StateSpaceModel, register_model
from otm.manifolds import Torus
from otm.manifolds.circle import TWO_PI, wrap_angle
from otm.settings import setting


@dataclass
class TorusRangeSettings(RangeWalkSettings):
    """``model.kind: torus_range``: the number of angles and the walk of each."""

    kind: str = setting("torus_range", "the registered model class (otm.filtering.MODELS)")
    mode: str = setting("dynamic", "dynamic (the only mode of this kind)")
    dim: int = setting(8, "the number of angles d (the state is on T^d)")
    u_true: float = setting(0.1, "the true (and known) velocity of every angle, rad per step")
    coupling: float = setting(0.0, "Kuramoto coupling: each angle also turns towards its two ring neighbours by "
                                   "coupling x (sin(theta_{i+1} - theta_i) + sin(theta_{i-1} - theta_i)) a step; "
                                   "0: independent angles, which the exact product grid filter solves")

    exact_keys = ("n_grid",)
    modes = ("dynamic",)

    def check(self, prefix: str = "model") -> None:
        check_int(f"{prefix}.dim", self.dim, 1)
        super().check(prefix)
        check_number(f"{prefix}.coupling", self.coupling, low=0.0,
                     allowed="must be >= 0 (0: independent angles)")


@register_model("torus_range")
class TorusRangeSensor(RangeWalk, StateSpaceModel):
    """d copies of the paper's dynamic S1 example: the state theta on T^d, each angle theta_i its own
    random walk theta_i + u + xi_i (the same known u) and its own range reading h(theta_i) + w_i
    (:class:`~otm.filtering.models.circle_range.CircleRangeSensor`'s h). With ``coupling`` > 0 each angle
    also turns towards its ring neighbours (Kuramoto), so no product of per-angle filters is exact. The
    filters see a d-dimensional state and reading and are not told how it factorises; the exact filter
    (:class:`~otm.filtering.grid.ProductGridFilter`) is, through the grid hooks, while the angles are
    independent. Scored by the per-angle geodesic error of the point estimate (each angle's posterior
    mean, so mass on the mirror mode -theta counts) and, the paper's, by the squared error of the
    estimate of f(theta) = mean_i d_S1(theta_i, 0), which cannot tell theta from -theta. At d = 1 the
    truths and readings are those of the S1 example with the same seed.
    """

    Settings = TorusRangeSettings
    input_dim = 1
    error_labels = {"f": ("mean_i d(theta_i, 0)", "rad", 1.0), "angle": ("per-angle geodesic error", "rad", 1.0)}

    def __init__(self, dim: int = TorusRangeSettings.dim, ell: float = TorusRangeSettings.ell,
                 noise_std: float = PAPER_NOISE_STD, process_std: float = PAPER_NOISE_STD,
                 u_true: float = TorusRangeSettings.u_true, coupling: float = TorusRangeSettings.coupling):
        if not 0.0 <= ell < 1.0:
            raise ValueError(f"ell must lie in [0, 1) (inside the unit room), got {ell}")
        self.dim = self.obs_dim = int(dim)
        self.ell, self.noise_std = float(ell), float(noise_std)
        self.process_std, self.u_true, self.coupling = float(process_std), float(u_true), float(coupling)
        # the exact product filter's hooks hold only while the angles move independently
        self.grid_angles = self.dim if self.coupling == 0 else None
        self.gibbs_angles = self.dim
        self.manifold = Torus(self.dim)

    @classmethod
    def from_settings(cls, ms: TorusRangeSettings):
        return cls(dim=int(ms.dim), ell=float(ms.ell), noise_std=float(ms.noise_std),
                   process_std=float(ms.process_std), u_true=float(ms.u_true), coupling=float(ms.coupling))

    def with_coupling(self, scale: float) -> "TorusRangeSensor":
        """The same model with its coupling times ``scale`` (the path reference's annealed rebuild)."""
        return TorusRangeSensor(dim=self.dim, ell=self.ell, noise_std=self.noise_std, process_std=self.process_std,
                                u_true=self.u_true, coupling=self.coupling * float(scale))

    def drift(self, x: torch.Tensor) -> torch.Tensor:
        """The coupling's turn of every angle, coupling (sin(theta_{i+1} - theta_i) + sin(theta_{i-1} - theta_i))."""
        return self.coupling * (torch.sin(x.roll(-1, -1) - x) + torch.sin(x.roll(1, -1) - x))

    def path_mirror(self, path: torch.Tensor, inputs: list) -> torch.Tensor:
        """The range sensor's symmetry carried along paths (K, C, T + 1, d) with the T inputs between their
        states: the last state theta_T -> -theta_T, each earlier one -theta_s - 2 (u_s + ... + u_{T-1}), the
        mirror image moving at the same velocity. An involution; for the whole ring it keeps every move's
        density too (the coupling depends on differences only), so the mirror mode is one move away."""
        k = path.shape[0]
        u = torch.stack([torch.zeros(k, dtype=torch.float64) if v is None else v.double().reshape(k, -1)[:, 0]
                         for v in inputs], 1) if inputs else torch.zeros(k, 0, dtype=torch.float64)
        after = torch.cat([u.flip(1).cumsum(1).flip(1), torch.zeros(k, 1, dtype=torch.float64)], 1)  # (K, T + 1)
        return wrap_angle(-path.double() - 2.0 * after[:, None, :, None])

    def transition_mean(self, x_prev: torch.Tensor, u) -> torch.Tensor:
        """Every angle's next value before its noise, theta + u + the coupling's turn: (K, n, d)."""
        u = torch.as_tensor(0.0 if u is None else u, dtype=x_prev.dtype, device=x_prev.device)
        if u.dim():
            u = u.reshape(u.shape[0], *([1] * (x_prev.dim() - 1)))
        return x_prev + u + (self.drift(x_prev) if self.coupling else 0.0)

    def propagate(self, x, u, generator=None):
        if self.coupling == 0:
            return super().propagate(x, u, generator)
        xi = torch.randn(x.shape, generator=generator, dtype=x.dtype, device=x.device)
        return wrap_angle(self.transition_mean(x, u) + self.process_std * xi)

    def transition_log_density(self, x_prev: torch.Tensor, x: torch.Tensor, u) -> torch.Tensor:
        """log p(theta_t = x | theta_{t-1} = x_prev) summed over the angles: (...), for points (..., d)."""
        mean = self.transition_mean(x_prev.double(), u)
        return wrapped_normal_log_density(x.double(), mean, self.process_std).sum(-1)

    def angle_log_likelihoods(self, y: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """log p(y_i | theta_i) of each angle's own reading: (K, n, d) for particles (K, n, d), y (K, d)."""
        hx = range_reading(x.double(), self.ell)
        r = (y.double().reshape(y.shape[0], 1, -1) - hx) / self.noise_std
        return -0.5 * r * r - math.log(self.noise_std * math.sqrt(2.0 * math.pi))

    def sample_prior(self, n, generator=None):
        return TWO_PI * torch.rand(n, self.dim, generator=generator)

    def h(self, x):
        return range_reading(x, self.ell)

    @staticmethod
    def f(theta: torch.Tensor) -> torch.Tensor:
        """mean_i d_S1(theta_i, 0) of points (..., d): (...)."""
        return distance_to_origin(theta).mean(-1)

    def errors(self, truth, estimate):
        angle = self.manifold.log(truth.double(), estimate.point().double()).square().mean(-1)
        return {"f": (estimate.expectation(self.f) - self.f(truth)) ** 2, "angle": angle}

    def grid_points(self, theta):
        return theta

    def __repr__(self):
        return f"TorusRangeSensor(dim={self.dim}, ell={self.ell}, noise_std={self.noise_std}, coupling={self.coupling})"
