"""Sequential importance resampling (the SIR particle filter's analysis step), on any manifold.

Importance weighting and resampling only touch particle indices, so they work for
points in any native representation (angles, poses, rotation matrices).
"""

from __future__ import annotations

import logging
import math

import torch

from otm.filtering.sequential import ParticleFilter
from otm.filtering.state_space import likelihood_refusal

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
    if method == "systematic":
        return resample_runs(x[None], w[None].log(), generator, n)[0]
    if method == "multinomial":
        return x[torch.multinomial(w / w.sum(), n, replacement=True, generator=generator)]
    raise ValueError(f"resampling method {method!r}: allowed systematic, multinomial")


def sir_update(model, x: torch.Tensor, y: torch.Tensor, generator: torch.Generator | None = None,
               method: str = "systematic") -> torch.Tensor:
    """Weight prior particles x by the likelihood of y, then resample: particles of the posterior."""
    w = importance_weights(model, x, y)
    log.debug("SIR update: ESS %.1f of %d", effective_sample_size(w), x.shape[0])
    return resample(x, w, generator, method)


def resample_indices(logw: torch.Tensor, generator: torch.Generator | None = None, n: int | None = None) -> torch.Tensor:
    """Systematic resampling of every run at once: the indices (K, n) of the particles kept, for
    log-weights (K, N)."""
    k, big_n = logw.shape
    n = big_n if n is None else int(n)
    w = torch.softmax(logw.double(), dim=-1)
    u = (torch.arange(n, dtype=torch.float64) + torch.rand(k, 1, generator=generator, dtype=torch.float64)) / n
    cdf = torch.cumsum(w, -1)
    return torch.searchsorted(cdf, u.to(cdf.device), right=True).clamp_max(big_n - 1)


def take(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """x[k, idx[k, j]] for runs k: (K, n, *point) from x (K, N, *point) and idx (K, n)."""
    return x[torch.arange(x.shape[0], device=x.device)[:, None], idx.to(x.device)]


def resample_runs(x: torch.Tensor, logw: torch.Tensor, generator: torch.Generator | None = None,
                  n: int | None = None) -> torch.Tensor:
    """Systematic resampling of every run at once: x (K, N, *point), log-weights (K, N) -> (K, n, *point)."""
    return take(x, resample_indices(logw, generator, n))


class SIRFilter(ParticleFilter):
    """The bootstrap particle filter in the form the field uses: propagate, weight by the likelihood,
    and resample (systematically) only when the effective sample size falls below ``ess_threshold``
    times the particles; estimates are the weighted posterior's.

    ``regularise`` > 0: after each resampling every particle moves by a Gaussian kernel jitter on the
    manifold, x <- exp_x(h L e), e ~ N(0, I), L the Cholesky factor of the weighted particles' covariance
    in the tangent space at their mean, h = ``regularise`` times the kernel's optimal bandwidth
    (4 / (N (d + 2)))^(1 / (d + 4)) (the regularised particle filter of Musso, Oudjane and Le Gland,
    2001). ``always``: resample at every update and estimate from the resampled particles (the
    textbook form some codes ship; kept to compare with). The effective sample size of every update
    (before resampling, averaged over the runs) is ``diagnostics["ess"]``, the share of (update, run)
    pairs that resampled ``diagnostics["resampled"]``.
    """

    name = "sir"
    state_keys = (*ParticleFilter.state_keys, "logw", "ess", "resampled")

    def __init__(self, particles: int, ess_threshold: float = 0.5, regularise: float = 0.0, always: bool = False):
        super().__init__(particles)
        self.ess_threshold, self.regularise, self.always = float(ess_threshold), float(regularise), bool(always)
        self.ess: list[float] = []
        self.resampled: list[float] = []
        self.logw: torch.Tensor | None = None

    def supports(self, model):
        return likelihood_refusal(model, "SIR")

    def start(self, model, sim, generator, prior_generator=None):
        super().start(model, sim, generator, prior_generator)
        self.ess, self.resampled = [], []
        self.logw = torch.full(self.x.shape[:2], -math.log(self.x.shape[1]), dtype=torch.float64)

    @property
    def weights(self) -> torch.Tensor:
        """The normalised weights (K, N), float64."""
        return torch.softmax(self.logw, dim=-1)

    def update(self, y):
        loglik = self.model.log_likelihood(y, self.x)
        self.count("likelihoods", self.x.shape[1])
        if self.always:
            w = torch.softmax(loglik.double(), dim=-1)
            self.ess.append(float((1.0 / (w * w).sum(-1)).mean()))
            self.resampled.append(1.0)
            self.x = resample_runs(self.x, loglik, self.generator)
            return
        logw = torch.log_softmax(self.logw + loglik.double(), dim=-1)
        w = logw.exp()
        ess = 1.0 / (w * w).sum(-1)                                            # (K,)
        self.ess.append(float(ess.mean()))
        low = ess < self.ess_threshold * self.x.shape[1]
        self.resampled.append(float(low.double().mean()))
        if bool(low.any()):
            runs = torch.nonzero(low).flatten()
            x = resample_runs(self.x[runs], logw[runs], self.generator)
            if self.regularise > 0:
                x = self._jitter(x, self.x[runs], w[runs])
            self.x = self.x.clone()
            self.x[runs] = x
            logw = logw.clone()
            logw[runs] = -math.log(self.x.shape[1])
        self.logw = logw

    def _jitter(self, x: torch.Tensor, before: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        """The resampled particles x (R, N, *point) moved by the kernel of the weighted particles ``before``."""
        m = self.model.manifold
        n, d = x.shape[1], m.tangent_dim
        base = m.mean(before, weights=w)
        v = m.log(base.unsqueeze(1).expand_as(before), before).double()                 # (R, N, d)
        mean = (w.unsqueeze(-1) * v).sum(1, keepdim=True)
        dv = v - mean
        cov = (w.unsqueeze(-1) * dv).transpose(1, 2) @ dv                                # (R, d, d)
        cov = cov + 1e-12 * torch.eye(d, dtype=torch.float64) * cov.diagonal(dim1=-2, dim2=-1).mean(-1)[:, None, None].clamp_min(1e-30)
        chol = torch.linalg.cholesky(cov)
        h = self.regularise * (4.0 / (n * (d + 2))) ** (1.0 / (d + 4))
        e = torch.randn(x.shape[0], n, d, generator=self.generator, dtype=torch.float64)
        step = h * (e @ chol.transpose(1, 2))
        return m.wrap(m.exp(x, step.to(x.dtype)))

    def point(self):
        if self.always:
            return super().point()
        return self.model.manifold.mean(self.x, weights=self.weights.to(self.x.dtype))

    def expectation(self, fn):
        if self.always:
            return super().expectation(fn)
        return (self.weights * fn(self.x).double()).sum(-1)

    def posterior_draws(self, n, generator):
        """The particles where every weight is equal (a random n of them), else n multinomial draws of
        the weighted particles."""
        if self.always or bool((self.logw == self.logw[:, :1]).all()):
            return super().posterior_draws(n, generator)
        idx = torch.multinomial(self.weights, n, replacement=True, generator=generator)
        return self.x[torch.arange(self.x.shape[0])[:, None], idx]

    @property
    def diagnostics(self):
        return {"ess": self.ess, "ess_min": min(self.ess) if self.ess else None,
                "resampled": sum(self.resampled) / len(self.resampled) if self.resampled else None}


class ProductSIRFilter(SIRFilter):
    """SIR run per angle, for models whose state is d angles each read by its own sensor
    (``angle_log_likelihoods``): every angle keeps its own weights and resamples on its own, and the
    particles' angles are recombined at random. Exact for independent angles (the product of d
    one-dimensional filters); with coupled angles the propagation pairs each angle with neighbours drawn
    from their own marginals (a mean-field approximation) - the baseline a user with a per-angle
    sensor would try first."""

    name = "sir_product"

    def supports(self, model):
        if not callable(getattr(model, "angle_log_likelihoods", None)):
            return "the product SIR needs a reading per angle (the model's angle_log_likelihoods)"
        return None

    def start(self, model, sim, generator, prior_generator=None):
        super().start(model, sim, generator, prior_generator)
        k, n, d = self.x.shape
        self.logw = torch.full((k, n, d), -math.log(n), dtype=torch.float64)

    @property
    def weights(self) -> torch.Tensor:
        """The normalised weights (K, N, d) of every angle, float64."""
        return torch.softmax(self.logw, dim=1)

    def update(self, y):
        k, n, d = self.x.shape
        loglik = self.model.angle_log_likelihoods(y, self.x)                     # (K, N, d)
        self.count("likelihoods", n)
        logw = torch.log_softmax(self.logw + loglik.double(), dim=1)
        w = logw.exp()
        ess = 1.0 / (w * w).sum(1)                                                # (K, d)
        self.ess.append(float(ess.mean()))
        low = ess < self.ess_threshold * n
        self.resampled.append(float(low.double().mean()))
        if bool(low.any()):
            # each (run, angle) pair that resamples draws its own indices; the others keep theirs
            flat_x = self.x.transpose(1, 2).reshape(k * d, n)
            flat_w = logw.transpose(1, 2).reshape(k * d, n)
            rows = torch.nonzero(low.reshape(-1)).flatten()
            flat_x = flat_x.clone()
            flat_x[rows] = resample_runs(flat_x[rows], flat_w[rows], self.generator)
            flat_w = flat_w.clone()
            flat_w[rows] = -math.log(n)
            self.x = flat_x.reshape(k, d, n).transpose(1, 2).contiguous()
            logw = flat_w.reshape(k, d, n).transpose(1, 2)
        self.logw = logw

    def point(self):
        w = self.weights.to(self.x.dtype)
        from otm.manifolds.circle import wrap_angle

        return wrap_angle(torch.atan2((w * torch.sin(self.x)).sum(1), (w * torch.cos(self.x)).sum(1)))

    def expectation(self, fn):
        return fn(self.posterior_draws(max(self.x.shape[1], 1), self.generator)).double().mean(-1)

    def posterior_draws(self, n, generator):
        """n draws of the product of the angles' weighted marginals."""
        k, big_n, d = self.x.shape
        idx = torch.multinomial(self.weights.transpose(1, 2).reshape(k * d, big_n), n, replacement=True,
                                generator=generator)
        flat = self.x.transpose(1, 2).reshape(k * d, big_n)
        return flat.gather(1, idx).reshape(k, d, n).transpose(1, 2)
