"""A reference posterior where no exact filter exists: tempered SMC with MCMC moves, many particles.

At every measurement the filter goes from its predictive to the posterior in tempering stages: the
likelihood enters as p(y | x)^beta, beta rising from 0 to 1 by steps chosen so that the effective
sample size falls to half the particles at each, then the particles are resampled (systematically)
and moved by random-walk Metropolis steps that leave the stage's target invariant. The target of a
particle is its state given its parent (the state it was propagated from),
p(x_t | x_{t-1}) p(y_t | x_t)^beta, so the moves need the model's transition density
(``transition_log_density``) as well as its likelihood. With enough particles its draws are exact
posterior samples up to Monte-Carlo error, which tests/test_protocol_filters.py and `make scaling-filter`
("The reference") measure against the exact grid filter where one exists and against a larger run of
itself where none does.
"""

from __future__ import annotations

import math

import torch

from otm.filtering.sequential import ParticleFilter
from otm.filtering.sir import resample_indices, take
from otm.filtering.state_space import likelihood_refusal

#: the most tempering stages one update may take
MAX_STAGES = 64


def next_tempering_step(loglik: torch.Tensor, beta: torch.Tensor, target_ess: float) -> torch.Tensor:
    """The largest increments of beta (per run) that keep the effective sample size of the weights
    step * loglik (K, N) at ``target_ess`` of the particles (the rest of the way to 1 where it allows)."""
    n = loglik.shape[1]
    lo = torch.zeros_like(beta)
    hi = (1.0 - beta).clamp_min(0.0)

    def ess(step):
        w = torch.softmax(step[:, None] * loglik, dim=-1)
        return 1.0 / (w * w).sum(-1)

    ok = ess(hi) >= target_ess * n
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        good = ess(mid) >= target_ess * n
        lo = torch.where(good, mid, lo)
        hi = torch.where(good, hi, mid)
    return torch.where(ok, (1.0 - beta).clamp_min(0.0), lo.clamp_min(1e-12))


class TemperedSMCFilter(ParticleFilter):
    """The reference: ``particles`` (say 10^5) moved through tempering stages with ``moves`` Metropolis
    sweeps each; the proposal's scale per run and dimension follows the particles' spread, adapted
    towards an acceptance of ~0.3."""

    name = "smc_reference"
    state_keys = (*ParticleFilter.state_keys, "parent", "scale", "stages", "acceptance")

    def __init__(self, particles: int, moves: int = 5, target_ess: float = 0.5):
        super().__init__(particles)
        self.moves, self.target_ess = int(moves), float(target_ess)
        self.stages: list[int] = []
        self.acceptance: list[float] = []
        self.parent: torch.Tensor | None = None
        self.scale: float = 0.5

    def supports(self, model):
        why = likelihood_refusal(model, "the tempered SMC reference")
        if why:
            return why
        if not callable(getattr(model, "transition_log_density", None)):
            return "the tempered SMC reference needs the model's transition density (transition_log_density)"
        return None

    def start(self, model, sim, generator, prior_generator=None):
        super().start(model, sim, generator, prior_generator)
        self.stages, self.acceptance, self.parent, self.u = [], [], None, None

    def predict(self, u):
        self.parent, self.u = self.x, u
        super().predict(u)

    def _log_target(self, x: torch.Tensor, y: torch.Tensor, beta: torch.Tensor) -> torch.Tensor:
        m = self.model
        out = beta[:, None] * m.log_likelihood(y, x).double()
        if self.parent is not None:
            out = out + m.transition_log_density(self.parent, x, self.u)
        return out

    def update(self, y):
        m, x = self.model, self.x
        k, n = x.shape[:2]
        loglik = m.log_likelihood(y, x).double()                                        # (K, N)
        self.count("likelihoods", n)
        beta = torch.zeros(k, dtype=torch.float64)
        stages = 0
        while bool((beta < 1).any()) and stages < MAX_STAGES:
            step = next_tempering_step(loglik, beta, self.target_ess)
            beta_new = (beta + step).clamp_max(1.0)
            idx = resample_indices((beta_new - beta)[:, None] * loglik, self.generator)
            x = take(x, idx)
            if self.parent is not None:    # each particle keeps its parent: the moves' target needs it
                self.parent = take(self.parent, idx)
            beta = beta_new
            x = self._move(x, y, beta)
            loglik = m.log_likelihood(y, x).double()
            self.count("likelihoods", n * (self.moves + 1))
            stages += 1
        self.stages.append(stages)
        self.x = x

    def _move(self, x: torch.Tensor, y: torch.Tensor, beta: torch.Tensor) -> torch.Tensor:
        m, g = self.model.manifold, self.generator
        k, n = x.shape[:2]
        base = m.mean(x)
        spread = m.log(base.unsqueeze(1).expand_as(x), x).double().std(1, keepdim=True).clamp_min(1e-6)
        current = self._log_target(x, y, beta)
        accepted = 0.0
        for _ in range(self.moves):
            step = self.scale * spread * torch.randn(k, n, m.tangent_dim, generator=g, dtype=torch.float64)
            prop = m.wrap(m.exp(x, step.to(x.dtype)))
            cand = self._log_target(prop, y, beta)
            accept = torch.rand(k, n, generator=g, dtype=torch.float64).log() < cand - current
            x = torch.where(accept.reshape(k, n, *[1] * (x.dim() - 2)), prop, x)
            current = torch.where(accept, cand, current)
            rate = float(accept.double().mean())
            accepted += rate / self.moves
            # Robbins-Monro towards an acceptance of 0.3, on the log scale
            self.scale = float(min(max(self.scale * math.exp(rate - 0.3), 1e-3), 10.0))
        self.acceptance.append(accepted)
        return x

    @property
    def diagnostics(self):
        return {"stages": self.stages, "acceptance": sum(self.acceptance) / max(len(self.acceptance), 1)}
