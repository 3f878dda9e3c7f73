"""The stochastic (perturbed-observation) ensemble Kalman filter's analysis step.

:func:`enkf_update` is the Euclidean step. :func:`enkf_update_manifold` applies it
in the manifold's chart at a base point (the ensemble's ``manifold.mean``): the
particles get their coordinates with ``manifold.chart_log``, are updated, and go back with
``manifold.chart_exp``. On S1 and T^d this is the EnKF on angles unwrapped around the circular
mean; on SE(2) the chart is the group's (the invariant EKF's, and the OT filter's Gaussian part).
A likelihood-free model (no ``noise_std``) gets :func:`enkf_update_simulated`: each member's reading is
drawn by the model's simulator, and the gain is read off the ensemble's simulated readings.
:class:`GatedEnKFFilter` (``enkf_gated``) is that update behind the OT filter's robust reading gate
(:mod:`otm.filtering.gating`): the measurement clipped to the gate, and each member whose simulated reading
lies outside it given a clean one, so the gain is the clean members' and no member moves by a spurious
innovation.
"""

from __future__ import annotations

import torch

from otm.filtering.gating import ReadingGate, linear_fit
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


def _covariances(xt: torch.Tensor, ys: torch.Tensor,
                 weights: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """The ensemble's C_xy (*lead, d, m) and C_yy (*lead, m, m) of states xt and readings ys (*lead, n, .);
    with 0/1 ``weights`` (*lead, n), over the members of weight 1."""
    w = torch.ones(ys.shape[:-1], dtype=ys.dtype, device=ys.device) if weights is None else weights.to(ys)
    w = w.unsqueeze(-1)
    count = w.sum(-2, keepdim=True)
    dx = xt - (w * xt).sum(-2, keepdim=True) / count
    dy = ys - (w * ys).sum(-2, keepdim=True) / count
    return (w * dx).transpose(-1, -2) @ dy / (count - 1), (w * dy).transpose(-1, -2) @ dy / (count - 1)


def _gain(c_xy: torch.Tensor, c_yy: torch.Tensor, ridge) -> torch.Tensor:
    """K = C_xy (C_yy + ridge I)^-1, (*lead, d, m); ``ridge`` a number or (*lead, 1, 1)."""
    eye = torch.eye(c_yy.shape[-1], dtype=torch.float64, device=c_yy.device)
    return torch.linalg.solve(c_yy + ridge * eye, c_xy.transpose(-1, -2)).transpose(-1, -2)


def _clean_readings(v: torch.Tensor, ys: torch.Tensor, inside: torch.Tensor, generator) -> torch.Tensor:
    """The readings ys (K, n, m), where a member is not ``inside`` (K, n) the inside members' least-squares fit
    of the readings on the states v (K, n, d) at its state plus the residual of a random inside member."""
    fit = linear_fit(v, ys, inside)
    pick = torch.multinomial(inside.double().cpu(), ys.shape[1], replacement=True, generator=generator)
    residual = torch.gather(ys - fit, 1, pick.to(ys.device).unsqueeze(-1).expand_as(ys))
    return torch.where(inside.unsqueeze(-1), ys, fit + residual)


def enkf_update_simulated(x_tangent: torch.Tensor, y_sim: torch.Tensor, y: torch.Tensor,
                          gate: float = 0.0, generator: torch.Generator | None = None) -> torch.Tensor:
    """x_i + K (y - y_sim_i) with K = C_xy C_yy^-1 from the members' simulated readings y_sim (*lead, n, m),
    their noise included: the perturbed-observation EnKF for a model that only simulates its readings (with
    additive Gaussian noise it is :func:`enkf_update` in law).

    ``gate`` > 0: the robust reading gate of that half-width (robust std) on each run's simulated readings
    (:class:`~otm.filtering.gating.ReadingGate`, refined on the states): y clipped to it, and each member
    outside it given a clean reading in place of its spurious one (the inside members' linear fit of the
    readings on the states, plus a random inside member's residual), so the gain is the clean members' and
    no member moves by a spurious innovation. ``generator`` draws those residuals.
    """
    xt, ys = x_tangent.double(), y_sim.double()
    if gate:
        lead, (n, m) = ys.shape[:-2], ys.shape[-2:]
        xf, yf = xt.reshape(-1, n, xt.shape[-1]), ys.reshape(-1, n, m)
        fitted = ReadingGate.fit(yf, gate).refine(xf, yf)
        y = fitted.clip(torch.as_tensor(y, dtype=torch.float64, device=ys.device).expand(*lead, m)
                        .reshape(-1, m)).reshape(*lead, m)
        ys = _clean_readings(xf, yf, fitted.inside.to(ys.device), generator).reshape(ys.shape)
    y = _as_readings(y, ys)
    c_xy, c_yy = _covariances(xt, ys)
    # a reading that no member's noise moves (a saturated coordinate) would make C_yy singular
    ridge = 1e-9 * c_yy.diagonal(dim1=-2, dim2=-1).mean(-1).clamp_min(1e-12)[..., None, None]
    return (xt + (y - ys) @ _gain(c_xy, c_yy, ridge).transpose(-1, -2)).to(x_tangent.dtype)


def enkf_update_manifold(model, x: torch.Tensor, y: torch.Tensor,
                         generator: torch.Generator | None = None,
                         base: torch.Tensor | None = None, gate: float = 0.0) -> torch.Tensor:
    """EnKF analysis of particles x (*lead, n, *point) on ``model.manifold`` in its chart at ``base``.

    v_i = chart_log_base(x_i), v_i <- enkf_update(v_i, h(x_i), y), x_i <- chart_exp_base(v_i). ``base``
    defaults to each ensemble's mean point (``manifold.mean``: the circular mean on S1). ``gate`` > 0: the
    gated update on simulated readings (:func:`enkf_update_simulated`), with or without a likelihood.
    """
    m = model.manifold
    if base is None:
        base = m.mean(x)
    axis = x.dim() - len(m.point_shape) - 1
    b = base.unsqueeze(axis).expand_as(x) if base.dim() < x.dim() else base.expand_as(x)
    if model.noise_std is None or gate:
        v = enkf_update_simulated(m.chart_log(b, x), model.observe(x, generator), y, gate, generator)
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


class GatedEnKFFilter(EnKFFilter):
    """The EnKF on simulated readings behind the robust reading gate of ``filter.gate`` (the gate the OT
    filter's Gaussian part uses): the EnKF a tracking engineer would run against outliers."""

    name = "enkf_gated"

    def __init__(self, particles: int, gate: float):
        super().__init__(particles)
        self.gate = float(gate)

    def update(self, y):
        self.x = enkf_update_manifold(self.model, self.x, y, self.generator, gate=self.gate)
        self.count("readings", self.x.shape[1])
