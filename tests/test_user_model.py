"""A model a user writes in Python runs through every filter without touching otm: here a random walk
on R^2 seen through its position, whose exact posterior is the Kalman filter's."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import torch

from otm.filtering import FILTERS, Simulation, StateSpaceModel, make_filters, run_filters
from otm.manifolds import Euclidean

ROOT = Path(__file__).resolve().parent.parent
Q_STD, R_STD, P0_STD = 0.2, 0.5, 1.0


class RandomWalk(StateSpaceModel):
    """x_t = x_{t-1} + u + N(0, Q_STD^2 I) in R^2, y = x + N(0, R_STD^2 I); prior N(0, P0_STD^2 I).

    The IEKF hooks make the invariant EKF the exact Kalman filter here (R^2 is abelian).
    """

    obs_dim, input_dim, noise_std = 2, 2, R_STD

    def __init__(self):
        self.manifold = Euclidean(2)

    def sample_prior(self, n, generator=None):
        return P0_STD * torch.randn(n, 2, generator=generator)

    def h(self, x):
        return x

    def propagate(self, x, u, generator=None):
        u = u.unsqueeze(-2) if x.dim() > u.dim() else u
        return x + u + Q_STD * torch.randn(x.shape, generator=generator)

    def simulate(self, runs, steps, generator=None):
        u = torch.tensor([0.3, -0.1]).expand(runs, 2)
        x = [self.sample_prior(runs, generator)]
        for _ in range(steps):
            x.append(self.propagate(x[-1], u, generator))
        truth = torch.stack(x, 1)
        ticks = torch.arange(2, steps + 1, 2)        # a measurement every second tick
        return Simulation(truth=truth, inputs=u[:, None].repeat(1, steps, 1), obs_ticks=ticks,
                          observations=self.observe(truth[:, ticks], generator),
                          prior_mean=torch.zeros(runs, 2), prior_cov=P0_STD ** 2 * torch.eye(2).expand(runs, 2, 2))

    # the invariant EKF's hooks: on R^2 the Kalman filter itself
    def iekf_prior(self, sim):
        return sim.prior_mean.double(), sim.prior_cov.double()

    def iekf_transition(self, mean, u):
        k = mean.shape[0]
        eye = torch.eye(2, dtype=torch.float64).expand(k, 2, 2)
        return mean + u.double(), eye, eye

    def iekf_Q(self):
        return Q_STD ** 2 * torch.eye(2, dtype=torch.float64)

    def iekf_observation(self, mean):
        return mean, torch.eye(2, dtype=torch.float64).expand(mean.shape[0], 2, 2)

    def iekf_R(self):
        return R_STD ** 2 * torch.eye(2, dtype=torch.float64)

    def iekf_retract(self, mean, xi):
        return mean + xi


def kalman_means(sim: Simulation) -> torch.Tensor:
    """The exact posterior means at every tick, (K, T + 1, 2), written out here independently of otm."""
    k, steps = sim.runs, sim.steps
    m = torch.zeros(k, 2, dtype=torch.float64)
    p = P0_STD ** 2                      # the covariance stays a multiple of I
    out = [m.clone()]
    obs = {int(t): j for j, t in enumerate(sim.obs_ticks)}
    for t in range(1, steps + 1):
        m, p = m + sim.inputs[:, t - 1].double(), p + Q_STD ** 2
        if t in obs:
            gain = p / (p + R_STD ** 2)
            m = m + gain * (sim.observations[:, obs[t]].double() - m)
            p = (1 - gain) * p
        out.append(m.clone())
    return torch.stack(out, 1)


def ot_gap_to_kalman(iterations: int, schedule: dict):
    """The OT filter with ``schedule`` and the IEKF (the Kalman filter here) on 6 random walks of 8
    ticks: (RMS gap of the OT means to the Kalman means, the posterior spread, the run, the filters)."""
    model = RandomWalk()
    sim = model.simulate(6, 8, torch.Generator().manual_seed(1))
    filters = make_filters(["ot", "iekf"], particles=300, optimizer={"iterations": iterations},
                           filter={"obs_per_particle": 5, **schedule})
    out = run_filters(model, sim, filters)
    gap = float((out.estimates["ot"].double() - kalman_means(sim)).norm(dim=-1)[:, 1:].square().mean().sqrt())
    return gap, float(out.sq_errors["iekf"]["sq_dist"].mean().sqrt()), out, filters


def test_every_filter_runs_on_a_model_written_here_and_tracks_the_exact_posterior():
    torch.manual_seed(0)
    model = RandomWalk()
    sim = model.simulate(6, 8, torch.Generator().manual_seed(1))
    filters = make_filters([k for k in FILTERS if k != "enkf_gated"], particles=300, optimizer={"iterations": 30},
                           filter={"iterations_first": 200, "obs_per_particle": 5})
    # the gated EnKF needs a gate (with no outliers, a wide one is the plain EnKF's update)
    filters |= make_filters(["enkf_gated"], particles=300, filter={"gate": 4.0})
    # every filter runs on R^2 but those that need hooks it does not give: the exact grid filter and the
    # per-angle SIR (a state of independent angles), the tempered SMC (a transition density), the path-Gibbs
    # references (a state of angles)
    refused = {k for k, f in filters.items() if f.supports(model)}
    assert refused == {"exact", "sir_product", "smc_reference", "gibbs_reference", "gibbs_reference_long"}
    out = run_filters(model, sim, {k: f for k, f in filters.items() if k not in refused})
    exact = kalman_means(sim)
    truth_err = {k: float(v["sq_dist"].mean().sqrt()) for k, v in out.sq_errors.items()}
    gap = {k: float((out.estimates[k].double() - exact).norm(dim=-1)[:, 1:].square().mean().sqrt())
           for k in out.estimates}
    # the IEKF is the Kalman filter here: the exact posterior means
    assert gap["iekf"] < 1e-4, gap
    # the particle filters estimate the same means with their Monte-Carlo and training errors,
    # far below the distance of the estimates to the truth (the posterior spread, ~0.4)
    post_sd = truth_err["iekf"]
    assert gap["sir"] < 0.25 * post_sd and gap["enkf"] < 0.25 * post_sd, (gap, post_sd)
    assert gap["enkf_gated"] < 0.25 * post_sd, (gap, post_sd)
    assert gap["ot"] < 0.5 * post_sd, (gap, post_sd)
    assert out.estimates["ot"].shape == (6, 9, 2) and out.sq_errors["sir"]["sq_dist"].shape == (6, 8)
    assert len(out.diagnostics["sir"]["ess"]) == 4 and 1 <= out.diagnostics["sir"]["ess_min"] <= 300


def test_a_filter_refuses_a_model_it_cannot_run_naming_what_is_missing():
    class NoGaussianNoise(RandomWalk):
        """Laplace measurement noise: a likelihood, but no Gaussian noise_std (the EnKF uses simulated
        readings) and no invariant EKF."""

        noise_std = None

        def observe(self, x, generator=None):
            u = torch.rand(x.shape, generator=generator) - 0.5
            return x - 0.5 * torch.sign(u) * torch.log1p(-2 * u.abs())

        def log_likelihood(self, y, x):
            return -(x - y.unsqueeze(-2)).abs().sum(-1) / 0.5

        iekf_prior = None

    model = NoGaussianNoise()
    sim = model.simulate(2, 2, torch.Generator().manual_seed(0))
    with pytest.raises(ValueError, match=r"filter iekf: .*iekf_prior"):
        run_filters(model, sim, make_filters(["sir", "iekf"]))
    # SIR needs only the likelihood, the EnKF only the simulated readings
    out = run_filters(model, sim, make_filters(["sir", "enkf"], particles=50))
    assert all(torch.isfinite(out.sq_errors[k]["sq_dist"]).all() for k in ("sir", "enkf"))


def _readme_model_block() -> str:
    text = (ROOT / "README.md").read_text()
    section = text.split("\n## Your own model\n", 1)[1].split("\n## ", 1)[0]
    (code,) = re.findall(r"```python\n(.*?)```", section, flags=re.S)
    return code


def test_the_readme_model_example_runs_as_written(capsys):
    exec(compile(_readme_model_block(), "README.md", "exec"), {"__name__": "__main__"})
    lines = capsys.readouterr().out.splitlines()
    assert [ln.split()[0] for ln in lines] == ["ot", "sir", "enkf"]
    assert all(0.0 < float(ln.split()[-1]) < 3.2 for ln in lines)
