"""The stochastic (perturbed-observation) ensemble Kalman filter's analysis step.

:func:`enkf_update` is the Euclidean step. :func:`enkf_update_manifold` applies it
in the tangent space at a base point (the ensemble's ``manifold.mean``): the
particles are unwrapped with ``manifold.log``, updated, and wrapped back with
``manifold.exp``. On S1 this is the EnKF on angles unwrapped around the circular mean.
"""

from __future__ import annotations

import torch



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


def enkf_update_manifold(model, x: torch.Tensor, y: torch.Tensor,
                         generator: torch.Generator | None = None,
                         base: torch.Tensor | None = None) -> torch.Tensor:
    """EnKF analysis of particles x on ``model.manifold`` in the tangent space at ``base``.

    v_i = log_base(x_i), v_i <- enkf_update(v_i, h(x_i), y), x_i <- exp_base(v_i).
    ``base`` defaults to the ensemble's mean point (``manifold.mean``: the circular mean on S1).
    """
    m = model.manifold
    if base is None:
        base = m.mean(x)
    b = base.expand_as(x)
    v = m.log(b, x)
    v = enkf_update(v, model.h(x), y, model.noise_std, generator)
    return m.wrap(m.exp(b, v))
