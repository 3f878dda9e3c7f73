"""A reference filter replayed from an earlier run's record, so that a reference that costs minutes is
run once for every run scored against it (the benchmarks' equal-compute reruns on the same simulations).

A dynamic run whose reference carries particles records, at every tick, the draws the scores read
(:meth:`~otm.filtering.sequential.SequentialFilter.posterior_draws`, at most ``eval.ed_particles`` of
them; all of them for the path-Gibbs reference's chains). :class:`ReplayedFilter` gives them back tick by
tick: its errors, calibration and energy-distance draws are those of the recorded draws.
"""

from __future__ import annotations

import torch

from otm.filtering.sequential import ParticleFilter


class ReplayedFilter(ParticleFilter):
    """The recorded draws of a filter, (K, T + 1, n, *point): at tick t its particles are ``draws[:, t]``;
    it propagates and updates nothing. Its costs are the recorded filter's (what computing it took)."""

    state_keys = ("tick",)

    def __init__(self, draws: torch.Tensor, costs: dict | None = None):
        super().__init__(draws.shape[2])
        self.draws, self.recorded_costs = draws, dict(costs or {})
        self.tick = 0

    def start(self, model, sim, generator, prior_generator=None):
        self.model, self.generator = model, generator
        self.draws = self.draws.to(sim.truth.device)
        self.reset_costs()
        self._costs.update(self.recorded_costs)
        self.tick = 0
        self.x = self.draws[:, 0]

    def predict(self, u):
        self.tick += 1
        self.x = self.draws[:, self.tick]

    def update(self, y):
        pass

    def load_state_dict(self, state):
        super().load_state_dict(state)
        self.x = self.draws[:, self.tick]

    @property
    def diagnostics(self):
        return {"replayed": True}
