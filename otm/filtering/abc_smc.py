"""ABC-SMC with an adaptive tolerance: the likelihood-free filter that needs only the model's simulators.

At every measurement y the predicted particles x_t (each with its anchor x_a, the particle it was at the
last measurement, or the prior draw) and one simulated reading y_i ~ observe(x_i) each are brought to
the ABC posterior of a shrinking tolerance eps, in
stages (Del Moral, Doucet and Jasra 2012, "An adaptive sequential Monte Carlo method for approximate
Bayesian computation"): each stage sets eps to the ``keep`` quantile of the particles' distances
rho(y, y_i) (so that share of them survives), resamples the survivors systematically, and moves every
particle by Metropolis-Hastings on (x_t, y_i) given its anchor: the proposal re-propagates the anchor
through every input since (all the ticks between two measurements) and simulates a new reading,
x' ~ p(. | x_a), y' ~ observe(x'), accepted iff rho(y, y') <= eps. That proposal is the target's own
prior factor, so the acceptance needs no density at all, and the move leaves the stage's target
p(x_a) p(x_t | x_a) p(y_i | x_t) 1{rho(y, y_i) <= eps} invariant. Its simulations are counted: a move
costs one propagation per particle per tick since the anchor, and one reading. A run
stops when its moves' acceptance falls below ``min_accept`` (each further stage would cost more
simulations for fewer new states), or after ``max_stages``.

rho is the Euclidean distance of readings scaled, coordinate by coordinate, by the spread of the
particles' first simulated readings. The rejection-ABC ablation of the OT filter is ``abc``
(:class:`otm.filtering.ot_filter.ABCFilter`): one tolerance, no moves.
"""

from __future__ import annotations

import math

import torch

from otm import stopping
from otm.filtering.sequential import ParticleFilter
from otm.filtering.sir import resample_indices, take
from otm.settings import FilterSettings


def row_quantile(x: torch.Tensor, q: float) -> torch.Tensor:
    """The q-quantile of every row of x (K, n), by torch.quantile's linear rule, without its limit on the
    input's size (2^24 entries: ABC-SMC at millions of particles)."""
    s = x.sort(dim=1).values
    h = q * (x.shape[1] - 1)
    lo = int(math.floor(h))
    hi = min(lo + 1, x.shape[1] - 1)
    return s[:, lo] + (h - lo) * (s[:, hi] - s[:, lo])


class ABCSMCFilter(ParticleFilter):
    """ABC-SMC of ``particles`` particles per run: stages of a tolerance that keeps ``keep`` of the
    particles, ``moves`` Metropolis-Hastings moves each, until the acceptance falls below ``min_accept``
    or ``max_stages`` stages have run."""

    name = "abc_smc"
    state_keys = (*ParticleFilter.state_keys, "anchor", "inputs", "updated", "tolerances", "stages", "acceptance")

    def __init__(self, particles: int, keep: float = FilterSettings.abc_smc_keep,
                 moves: int = FilterSettings.abc_smc_moves, min_accept: float = FilterSettings.abc_smc_min_accept,
                 max_stages: int = FilterSettings.abc_smc_stages):
        super().__init__(particles)
        self.keep, self.moves = float(keep), int(moves)
        self.min_accept, self.max_stages = float(min_accept), int(max_stages)

    def memory_needs(self, model, runs):
        # parents, proposals and their readings beside the particles
        point = 8 * max(1, math.prod(model.manifold.point_shape))
        return [("filter.particles", self.n, 6 * runs * self.n * (point + 8 * model.obs_dim))]

    def start(self, model, sim, generator, prior_generator=None):
        super().start(model, sim, generator, prior_generator)
        self.sim = sim
        self.anchor, self.inputs, self.updated = None, [], True
        self.tolerances, self.stages, self.acceptance = [], [], []

    def predict(self, u):
        if self.updated:          # the first tick after a measurement: the particles become the anchors
            self.anchor, self.inputs, self.updated = self.x, [], False
        self.inputs.append(u)
        super().predict(u)

    def _propose(self, anchor: torch.Tensor | None, share: float) -> torch.Tensor:
        """Fresh states of every particle from its anchor through the inputs since (the filter's prior
        with no anchor); ``share``: the share of the runs still moving (what the proposals cost, per run)."""
        if anchor is None:
            return self.model.filter_prior(self.sim, self.n, self.generator).to(self.x.dtype)
        x = anchor
        for u in self.inputs:     # a loop over the ticks since the anchor, not over particles
            x = self.model.propagate(x, u, self.generator)
        self.count("propagations", self.n * share * len(self.inputs))
        return x

    def _readings(self, x: torch.Tensor, share: float = 1.0) -> torch.Tensor:
        self.count("readings", self.n * share)
        return self.model.observe(x, self.generator).double()

    def update(self, y):
        if self.updated and self.stages:
            raise RuntimeError("abc_smc: two updates without a predict between them (its moves re-propagate "
                               "each particle's anchor)")
        x = self.x
        k, n = x.shape[:2]
        y = torch.as_tensor(y, dtype=torch.float64).reshape(k, 1, -1)
        ys = self._readings(x)
        scale = ys.std(1, keepdim=True).clamp_min(1e-12)

        def distance(readings):
            return ((readings - y) / scale).square().sum(-1).sqrt()

        dist = distance(ys)
        eps = torch.full((k,), math.inf, dtype=torch.float64)
        active = torch.ones(k, dtype=torch.bool)
        anchor = self.anchor
        rows = torch.arange(n).expand(k, n)
        point_dims = (1,) * (x.dim() - 2)
        stages, accept_last = 0, torch.ones(k, dtype=torch.float64)
        while stages < self.max_stages and bool(active.any()):
            stopping.check()
            # every particle lies within the current tolerance here: the next keeps the nearest `keep` of them
            eps_new = torch.where(active, row_quantile(dist, self.keep), eps)
            alive = dist <= eps_new[:, None]
            idx = resample_indices(torch.where(alive, 0.0, -math.inf), self.generator)
            idx = torch.where(active[:, None], idx, rows)
            x, dist = take(x, idx), take(dist, idx)
            if anchor is not None:
                anchor = take(anchor, idx)
            accepted = torch.zeros(k, dtype=torch.float64)
            share = float(active.double().mean())
            for _ in range(self.moves):
                xp = self._propose(anchor, share)
                dp = distance(self._readings(xp, share))
                ok = (dp <= eps_new[:, None]) & active[:, None]
                x = torch.where(ok.reshape(k, n, *point_dims), xp, x)
                dist = torch.where(ok, dp, dist)
                accepted += ok.double().mean(1)
            accept_last = torch.where(active, accepted / self.moves, accept_last)
            eps = eps_new
            active = active & (accept_last >= self.min_accept)
            stages += 1
        self.x, self.anchor, self.updated = x, anchor, True
        self.tolerances.append(float(eps.mean()))
        self.stages.append(stages)
        self.acceptance.append(float(accept_last.mean()))

    @property
    def diagnostics(self):
        return {"tolerance": self.tolerances, "stages": self.stages, "acceptance": self.acceptance}
