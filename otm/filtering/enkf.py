"""The stochastic (perturbed-observation) ensemble Kalman filter's analysis step.

:func:`enkf_update` is the Euclidean step. :func:`enkf_update_manifold` applies it
in the tangent space at a base point (the ensemble's circular/Karcher mean): the
particles are unwrapped with ``manifold.log``, updated, and wrapped back with
``manifold.exp``. On S1 this is the EnKF on angles unwrapped around the circular mean.
"""

from __future__ import annotations

import torch

from otm.manifolds import SE2, Circle, Euclidean, Manifold, Torus


def enkf_update(x_tangent: torch.Tensor, hx: torch.Tensor, y: torch.Tensor, noise_std: float,
                generator: torch.Generator | None = None) -> torch.Tensor:
    """x_i + K (y + W_i - h(x_i)) with K = C_xh (C_hh + R)^-1 from ensemble covariances.

    x_tangent (n, d), hx (n, m), y (m,); W_i ~ N(0, noise_std^2 I_m) perturb the
    observation per member, so the analysis ensemble has the Kalman covariance in
    the linear-Gaussian case. Returns (n, d).
    """
    n, m = hx.shape
    xt = x_tangent.double()
    hxd = hx.double()
    y = torch.as_tensor(y, dtype=torch.float64).reshape(1, m)
    dx = xt - xt.mean(0)
    dh = hxd - hxd.mean(0)
    c_xh = dx.T @ dh / (n - 1)
    c_hh = dh.T @ dh / (n - 1)
    s = c_hh + noise_std ** 2 * torch.eye(m, dtype=torch.float64)
    gain = torch.linalg.solve(s, c_xh.T).T  # (d, m)
    w = noise_std * torch.randn(n, m, generator=generator, dtype=torch.float64)
    return (xt + (y + w - hxd) @ gain.T).to(x_tangent.dtype)


def karcher_mean(manifold: Manifold, x: torch.Tensor, init: torch.Tensor | None = None,
                 iters: int = 20, tol: float = 1e-7) -> torch.Tensor:
    """Fixed point of b <- exp_b(mean_i log_b(x_i)) (a local Frechet mean), from ``init`` or x[0]."""
    b = x[0] if init is None else init
    for _ in range(iters):
        v = manifold.log(b.expand_as(x), x).mean(0)
        b = manifold.exp(b, v)
        if float(v.norm()) < tol:
            break
    return b


def ensemble_base_point(manifold: Manifold, x: torch.Tensor) -> torch.Tensor:
    """The point whose tangent space the EnKF works in: circular mean of angles, Euclidean mean otherwise.

    S1 and torus: atan2 of the mean embedding per angle; SE(2): mean position and circular
    mean heading; Euclidean: the mean; other manifolds: a Karcher mean started at x[0].
    """
    if isinstance(manifold, (Circle, Torus)):
        return manifold.wrap(torch.atan2(torch.sin(x).mean(0), torch.cos(x).mean(0)))
    if isinstance(manifold, SE2):
        th = x[:, 2]
        head = torch.atan2(torch.sin(th).mean(), torch.cos(th).mean()).reshape(1)
        return manifold.wrap(torch.cat([x[:, :2].mean(0), head]))
    if isinstance(manifold, Euclidean):
        return x.mean(0)
    return karcher_mean(manifold, x)


def enkf_update_manifold(model, x: torch.Tensor, y: torch.Tensor,
                         generator: torch.Generator | None = None,
                         base: torch.Tensor | None = None) -> torch.Tensor:
    """EnKF analysis of particles x on ``model.manifold`` in the tangent space at ``base``.

    v_i = log_base(x_i), v_i <- enkf_update(v_i, h(x_i), y), x_i <- exp_base(v_i).
    ``base`` defaults to :func:`ensemble_base_point`.
    """
    m = model.manifold
    if base is None:
        base = ensemble_base_point(m, x)
    b = base.expand_as(x)
    v = m.log(b, x)
    v = enkf_update(v, model.h(x), y, model.noise_std, generator)
    return m.wrap(m.exp(b, v))
