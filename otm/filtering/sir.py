"""Sequential importance resampling (the SIR particle filter's analysis step), on any manifold.

Importance weighting and resampling only touch particle indices, so they work for
points in any native representation (angles, poses, rotation matrices).
"""

from __future__ import annotations

import logging

import torch

log = logging.getLogger(__name__)


def importance_weights(model, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Normalised weights w_i proportional to p(y | x_i), computed by a log-sum-exp safe softmax."""
    logw = model.log_likelihood(y, x)
    return torch.softmax(logw.double(), dim=0).to(logw.dtype)


def effective_sample_size(w: torch.Tensor) -> float:
    """Kish's ESS = (sum w)^2 / sum w^2 (= 1 / sum w^2 for normalised weights)."""
    w = w.double()
    return float(w.sum() ** 2 / (w * w).sum())


def resample(x: torch.Tensor, w: torch.Tensor, generator: torch.Generator | None = None,
             method: str = "systematic", n: int | None = None) -> torch.Tensor:
    """n (default len(x)) equally weighted particles drawn from sum_i w_i delta_{x_i}.

    ``systematic``: one uniform offset, points (k + u) / n against the weights' CDF;
    ``multinomial``: independent draws.
    """
    n = x.shape[0] if n is None else int(n)
    w = w.double()
    w = w / w.sum()
    if method == "systematic":
        u = (torch.arange(n, dtype=torch.float64) + torch.rand((), generator=generator, dtype=torch.float64)) / n
        cdf = torch.cumsum(w, 0)
        idx = torch.searchsorted(cdf, u.to(cdf.device), right=True).clamp_max(w.numel() - 1)
    elif method == "multinomial":
        idx = torch.multinomial(w, n, replacement=True, generator=generator)
    else:
        raise ValueError(f"resampling method {method!r}: allowed systematic, multinomial")
    return x[idx]


def sir_update(model, x: torch.Tensor, y: torch.Tensor, generator: torch.Generator | None = None,
               method: str = "systematic") -> torch.Tensor:
    """Weight prior particles x by the likelihood of y, then resample: particles of the posterior."""
    w = importance_weights(model, x, y)
    log.debug("SIR update: ESS %.1f of %d", effective_sample_size(w), x.shape[0])
    return resample(x, w, generator, method)
