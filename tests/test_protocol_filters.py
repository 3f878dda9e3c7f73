"""The baselines in the forms their fields use, the ablations as filters, the coupled torus and its
reference, and the calibration statistics: each checked against an exact answer."""

from __future__ import annotations

import math

import pytest
import torch

from otm.filtering import make_filters, run_filters
from otm.filtering.grid import ProductGridFilter
from otm.filtering.models import TorusRangeSensor
from otm.filtering.sir import SIRFilter, resample_runs
from otm.filtering.smc_reference import TemperedSMCFilter
from otm.metrics import bootstrap_ci, circular_hpd_levels

from test_user_model import RandomWalk, kalman_means


def _gap(out, name, sim):
    """RMS distance of a filter's estimates to the Kalman means (ticks 1..T)."""
    return float((out.estimates[name].double() - kalman_means(sim)).norm(dim=-1)[:, 1:].square().mean().sqrt())


def test_standard_sir_weights_and_resamples_only_when_the_ess_falls():
    model = RandomWalk()
    sim = model.simulate(8, 10, torch.Generator().manual_seed(2))
    filters = make_filters(["sir", "sir_reg", "sir_always", "iekf"], particles=3000)
    out = run_filters(model, sim, filters)
    spread = float(out.sq_errors["iekf"]["sq_dist"].mean().sqrt())   # the posterior's own spread
    for k in ("sir", "sir_reg", "sir_always"):
        assert _gap(out, k, sim) < 0.15 * spread, (k, _gap(out, k, sim), spread)
    # the standard form resampled at only some updates; the textbook one at all
    assert 0 < out.diagnostics["sir"]["resampled"] < 1 and out.diagnostics["sir_always"]["resampled"] == 1
    assert out.diagnostics["sir"]["costs"] == {"propagations": 3000 * 10, "readings": 0, "likelihoods": 3000 * 5}


def test_sir_always_is_the_textbook_step():
    """Resample at every update from the likelihood alone, estimate from the resampled particles."""
    model = RandomWalk()
    sim = model.simulate(2, 2, torch.Generator().manual_seed(0))
    f = SIRFilter(50, always=True)
    f.start(model, sim, torch.Generator().manual_seed(1), torch.Generator().manual_seed(2))
    f.predict(sim.inputs[:, 0])
    f.predict(sim.inputs[:, 1])
    x, g = f.x.clone(), torch.Generator().set_state(f.generator.get_state())
    f.update(sim.observations[:, 0])
    expected = resample_runs(x, model.log_likelihood(sim.observations[:, 0], x), g)
    assert torch.equal(f.x, expected) and torch.equal(f.point(), expected.mean(1))


def test_the_regularised_sir_keeps_the_posterior_and_leaves_no_duplicates():
    model = RandomWalk()
    sim = model.simulate(4, 6, torch.Generator().manual_seed(3))
    f = make_filters(["sir_reg"], particles=2000, filter={"ess_threshold": 1.0})["sir_reg"]
    out = run_filters(model, sim, {"sir_reg": f, **make_filters(["iekf"])})
    spread = float(out.sq_errors["iekf"]["sq_dist"].mean().sqrt())
    assert _gap(out, "sir_reg", sim) < 0.15 * spread
    assert torch.unique(f.x[0], dim=0).shape[0] == f.x.shape[1]      # the jitter separates the copies


def test_the_gaussian_map_filter_is_the_kalman_filter_on_a_linear_gaussian_model():
    model = RandomWalk()
    sim = model.simulate(6, 8, torch.Generator().manual_seed(4))
    out = run_filters(model, sim, make_filters(["gaussian", "iekf"], particles=2000,
                                               filter={"obs_per_particle": 5}))
    spread = float(out.sq_errors["iekf"]["sq_dist"].mean().sqrt())
    assert _gap(out, "gaussian", sim) < 0.1 * spread, _gap(out, "gaussian", sim)


def test_abc_keeps_the_draws_whose_readings_lie_nearest_and_with_no_localisation_is_the_prior():
    model = RandomWalk()
    sim = model.simulate(4, 4, torch.Generator().manual_seed(5))
    local = make_filters(["abc"], particles=500, filter={"localise": 0.1, "obs_per_particle": 4})
    out = run_filters(model, sim, {**local, **make_filters(["iekf"])})
    assert _gap(out, "abc", sim) < 0.6 * float(out.sq_errors["iekf"]["sq_dist"].mean().sqrt()) + 0.2
    prior = make_filters(["abc"], particles=500, filter={"localise": 1.0})["abc"]
    sir_prior = make_filters(["sir"], particles=500)["sir"]
    gens = {"abc": torch.Generator().manual_seed(9), "sir": torch.Generator().manual_seed(9)}
    both = run_filters(model, sim, {"abc": prior, "sir": sir_prior}, gens)
    # localise = 1 keeps every draw: the particles are the prior's, propagated and never moved
    assert torch.allclose(both.estimates["abc"][:, 0], both.estimates["sir"][:, 0], atol=1e-6)
    assert prior.updates == 2 and prior.costs["readings"] == 500 * 30 * 2


def test_coupling_zero_is_the_independent_model_and_coupling_refuses_the_product_filter():
    a, b = TorusRangeSensor(dim=4), TorusRangeSensor(dim=4, coupling=0.0)
    x = torch.rand(2, 10, 4) * 6.28
    u = torch.full((2, 1), 0.1)
    assert torch.equal(a.propagate(x, u, torch.Generator().manual_seed(0)),
                       b.propagate(x, u, torch.Generator().manual_seed(0)))
    coupled = TorusRangeSensor(dim=4, coupling=0.3)
    assert ProductGridFilter().supports(coupled) and ProductGridFilter().supports(a) is None
    # the drift turns each angle towards its neighbours
    x = torch.tensor([[0.0, 0.5, 0.0, 0.0]])
    drift = coupled.drift(x)
    assert drift[0, 1] < 0 and drift[0, 0] > 0 and drift[0, 2] > 0


def test_the_product_sir_is_exact_for_independent_angles():
    model = TorusRangeSensor(dim=3)
    sim = model.simulate(6, 8, torch.Generator().manual_seed(6))
    out = run_filters(model, sim, make_filters(["sir_product", "exact"], particles=3000))
    rmse = {k: float(v["angle"].mean().sqrt()) for k, v in out.sq_errors.items()}
    assert rmse["sir_product"] < rmse["exact"] * 1.15 + 0.01, rmse


def _moment_gap(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """The largest difference, over the angles, of the posteriors' first circular moments E[e^{i theta}],
    per run, from draws (K, n, d) of each."""
    return (torch.exp(1j * a.double()).mean(1) - torch.exp(1j * b.double()).mean(1)).abs().max(1).values


@pytest.mark.slow
def test_the_tempered_smc_reference_agrees_with_the_exact_filter():
    """Monte-Carlo error only: measured 0.01-0.05 at 50 000 particles over three ticks (0.01 for a plain
    SIR with 400 000); the bar is twice that. (The coupled torus's reference is gibbs_reference, checked
    with coupling in tests/test_gibbs_reference.py.)"""
    model = TorusRangeSensor(dim=3)
    sim = model.simulate(4, 3, torch.Generator().manual_seed(7))
    smc, exact = TemperedSMCFilter(50_000), ProductGridFilter(2048)
    run_filters(model, sim, {"smc": smc, "exact": exact})
    g = torch.Generator().manual_seed(0)
    gap = _moment_gap(smc.posterior_draws(50_000, g), exact.posterior_draws(50_000, g))
    assert bool((gap < 0.1).all()), gap


def test_the_exact_filter_is_calibrated_and_the_intervals_cover():
    model = TorusRangeSensor(dim=2)
    sim = model.simulate(40, 8, torch.Generator().manual_seed(9))
    out = run_filters(model, sim, {"exact": ProductGridFilter(1024)})
    hpd50, hpd90 = (float(out.calibration["exact"][c].mean()) for c in ("hpd50", "hpd90"))
    assert abs(hpd50 - 0.5) < 0.12 and abs(hpd90 - 0.9) < 0.08, (hpd50, hpd90)
    # an over-confident sample (a point mass) is never calibrated
    levels = circular_hpd_levels(torch.full((5, 50, 1), 1.0), torch.full((5, 1), 2.0))
    assert bool((levels == 0).all()) or bool((levels > 0.9).all())
    lo, hi = bootstrap_ci(torch.arange(100.0))
    assert lo < 49.5 < hi and hi - lo < 15


def test_snapshots_keep_a_bounded_subset_of_the_particles(monkeypatch):
    """Figures' snapshots hold at most SNAPSHOT_POINTS of run 0's particles a tick (a random subset, the
    same for every filter at a tick), so a SIR with millions of particles does not hold them at every tick."""
    from otm.filtering import sequential
    monkeypatch.setattr(sequential, "SNAPSHOT_POINTS", 50)
    model = TorusRangeSensor(dim=2)
    sim = model.simulate(2, 3, torch.Generator().manual_seed(3))
    out = run_filters(model, sim, make_filters(["sir", "sir_always"], particles=400))
    for name in ("sir", "sir_always"):
        snaps = out.snapshots[name]
        assert snaps.shape == (len(out.snapshot_ticks), 50, 2)
        assert len({tuple(p.tolist()) for p in snaps[0]}) == 50     # tick 0: 50 distinct prior draws
    small = run_filters(model, sim, make_filters(["sir"], particles=40))
    assert small.snapshots["sir"].shape[1] == 40
