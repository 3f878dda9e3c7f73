"""The stochastic (perturbed-observation) ensemble Kalman filter's analysis step.

:func:`enkf_update` is the Euclidean step. :func:`enkf_update_manifold` applies it
in the manifold's chart at a base point (the ensemble's ``manifold.mean``): the
particles get their coordinates with ``manifold.chart_log``, are updated, and go back with
``manifold.chart_exp``. On S1 and T^d this is the EnKF on angles unwrapped around the circular
mean; on SE(2) the chart is the group's (the invariant EKF's, and the OT filter's Gaussian part).
A likelihood-free model (no ``noise_std``) gets :func:`enkf_update_simulated`: each member's reading is
drawn by the model's simulator, and the gain is read off the ensemble's simulated readings.
"""

from __future__ import annotations

import torch

from otm.filtering.sequential import ParticleFilter


def enkf_update(x_tangent: torch.Tensor, hx: torch.Tensor, y: torch.Tensor, noise_std: float,
                generator: torch.Generator | None = None) -> torch.Tensor:
    """x_i + K (y + W_i - h(x_i)) with K = C_xh (C_hh + R)^-1 from ensemble covariances.

    x_tangent (*lead, n, d), hx (*lead, n, m), y (m,) or (*lead, m): each leading index (a run) its own
    ensemble and gain. W_i ~ N(0, noise_std^2 I_m) perturb the observation per member, so the
    analysis ensemble has the Kalman covariance in the linear-Gaussian case.
    """
    xt, hxd, y = x_tangent.double(), hx.double(), _as_readings(y, hx)
    c_xh, c_hh = _covariances(xt, hxd)
    gain = _gain(c_xh, c_hh, noise_std ** 2)
    w = noise_std * torch.randn(hx.shape, generator=generator, dtype=torch.float64).to(hxd.device)
    return (xt + (y + w - hxd) @ gain.transpose(-1, -2)).to(x_tangent.dtype)


def _as_readings(y, like: torch.Tensor) -> torch.Tensor:
    """y (m,) or (*lead, m) as float64 (*lead, 1, m), to broadcast against the members' readings."""
    m = like.shape[-1]
    y = torch.as_tensor(y, dtype=torch.float64, device=like.device)
    return y.reshape(*y.shape[:-1], 1, m) if y.dim() else y.reshape(1, 1)


def _covariances(xt: torch.Tensor, ys: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The ensemble's C_xy (*lead, d, m) and C_yy (*lead, m, m) of states xt and readings ys (*lead, n, .)."""
    n = ys.shape[-2]
    dx = xt - xt.mean(-2, keepdim=True)
    dy = ys - ys.mean(-2, keepdim=True)
    return dx.transpose(-1, -2) @ dy / (n - 1), dy.transpose(-1, -2) @ dy / (n - 1)


def _gain(c_xy: torch.Tensor, c_yy: torch.Tensor, ridge) -> torch.Tensor:
    """K = C_xy (C_yy + ridge I)^-1, (*lead, d, m); ``ridge`` a number or (*lead, 1, 1)."""
    eye = torch.eye(c_yy.shape[-1], dtype=torch.float64, device=c_yy.device)
    return torch.linalg.solve(c_yy + ridge * eye, c_xy.transpose(-1, -2)).transpose(-1, -2)


def enkf_update_simulated(x_tangent: torch.Tensor, y_sim: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """x_i + K (y - y_sim_i) with K = C_xy C_yy^-1 from the members' simulated readings y_sim (*lead, n, m),
    their noise included: the perturbed-observation EnKF for a model that only simulates its readings (with
    additive Gaussian noise it is :func:`enkf_update` in law)."""
    xt, ys, y = x_tangent.double(), y_sim.double(), _as_readings(y, y_sim)
    c_xy, c_yy = _covariances(xt, ys)
    # a reading that no member's noise moves (a saturated coordinate) would make C_yy singular
    ridge = 1e-9 * c_yy.diagonal(dim1=-2, dim2=-1).mean(-1).clamp_min(1e-12)[..., None, None]
    return (xt + (y - ys) @ _gain(c_xy, c_yy, ridge).transpose(-1, -2)).to(x_tangent.dtype)


def enkf_update_manifold(model, x: torch.Tensor, y: torch.Tensor,
                         generator: torch.Generator | None = None,
                         base: torch.Tensor | None = None) -> torch.Tensor:
    """EnKF analysis of particles x (*lead, n, *point) on ``model.manifold`` in its chart at ``base``.

    v_i = chart_log_base(x_i), v_i <- enkf_update(v_i, h(x_i), y), x_i <- chart_exp_base(v_i). ``base``
    defaults to each ensemble's mean point (``manifold.mean``: the circular mean on S1).
    """
    m = model.manifold
    if base is None:
        base = m.mean(x)
    axis = x.dim() - len(m.point_shape) - 1
    b = base.unsqueeze(axis).expand_as(x) if base.dim() < x.dim() else base.expand_as(x)
    if model.noise_std is None:
        v = enkf_update_simulated(m.chart_log(b, x), model.observe(x, generator), y)
    else:
        v = enkf_update(m.chart_log(b, x), model.h(x), y, model.noise_std, generator)
    return m.wrap(m.chart_exp(b, v))


class EnKFFilter(ParticleFilter):
    """The stochastic EnKF on the manifold: the update in the manifold's chart at each run's ensemble mean."""

    name = "enkf"

    def memory_needs(self, model, runs):
        # the tangent coordinates, readings and perturbations of every member, float64
        extra = 4 * runs * self.n * 8 * (model.manifold.tangent_dim + 2 * model.obs_dim)
        return [*super().memory_needs(model, runs), ("filter.particles", self.n, extra)]

    def update(self, y):
        self.x = enkf_update_manifold(self.model, self.x, y, self.generator)
        self.count("readings", self.x.shape[1])
