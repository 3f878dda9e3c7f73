"""The entropic part of the potential: the quantised atoms and the LP dual, its gradient map (the barycentric
projection), the circle's windowed sums, the fit inside the trainer, and its settings."""

from __future__ import annotations

import math

import numpy as np
import ot
import pytest
import torch

from otm.api import fit_transport
from otm.manifolds import SE2, SO3, Circle
from otm.settings import ConfigError, NetworkSettings
from otm.transport.exact_solvers import circle_ot
from otm.transport.entropic import (EntropicPotential, circle_dual, fit_entropic_potential, quantise, uses_entropic,
                                    weighted_dual)
from otm.transport.known_maps import CircleQuantileProblem, WrappedMixture, score_map


def _gen(seed=0):
    return torch.Generator().manual_seed(seed)


def _wrapped(mean, scale, n, g):
    return torch.remainder(mean + scale * torch.randn(n, generator=g), 2 * math.pi)


def test_quantise_moves_every_sample_to_its_nearest_atom():
    m = SE2()
    y = m.random_uniform(500, _gen(1))
    atoms, masses = quantise(m, y, 40)
    assert torch.equal(atoms, y[:40])
    nearest = m.pairwise_sq_dist(y, atoms).argmin(-1)
    torch.testing.assert_close(masses, torch.bincount(nearest, minlength=40).double() / 500)
    assert float(masses.sum()) == pytest.approx(1.0) and bool((masses >= 1 / 500).all())  # an atom is its own sample


def test_weighted_dual_is_an_optimal_dual():
    """Strong duality: E_P[min_j c(x, y_j) - psi_j] + sum_j m_j psi_j is the LP's optimal cost."""
    m = SO3()
    g = _gen(2)
    x, y = m.random_uniform(300, g), m.random_uniform(200, g)
    atoms, masses = quantise(m, y, 25)
    psi, cost = weighted_dual(m, x, atoms, masses)
    exact = ot.emd2(np.full(300, 1 / 300), masses.numpy(), cost)
    dual = (cost - psi.numpy()[None, :]).min(1).mean() + float((masses * psi).sum())
    assert dual == pytest.approx(exact, rel=1e-8)


@pytest.mark.parametrize("target", [(2.5, 0.4), (math.pi, 0.05), (2.7, 0.6)], ids=["shift", "contract", "split"])
def test_circle_dual_is_an_optimal_dual(target):
    """The circle's O(n log n) dual: its c-transform is attained at each source's own atom (the plan) and
    the dual value is the exact cost."""
    m = Circle()
    g = _gen(9)
    x, y = _wrapped(0.0, 0.3 if target[1] == 0.6 else 1.0, 3000, g), _wrapped(*target, 3000, g)
    xs, ys, psi, best = circle_dual(m, x, y)
    cost = 0.5 * m.pairwise_sq_dist(xs, ys) - psi
    own = cost[torch.arange(3000), best]
    assert float((own - cost.min(-1).values).max()) < 1e-12
    assert torch.equal(torch.sort(best).values, torch.arange(3000))  # a permutation: every atom held once
    exact, _ = circle_ot(x.numpy(), y.numpy())
    assert float(own.mean() + psi.mean()) == pytest.approx(exact, rel=1e-10)


@pytest.mark.parametrize("manifold", [Circle(), SO3(), SE2()], ids=lambda m: type(m).__name__)
def test_gradient_map_is_the_barycentric_projection(manifold):
    g = _gen(3)
    atoms = manifold.random_uniform(30, g)
    part = EntropicPotential(manifold, atoms, torch.randn(30, generator=g, dtype=torch.float64), 0.3)
    x = manifold.random_uniform(50, g).double()
    moved = manifold.exp(x, -manifold.riemannian_grad(part, x))
    w = torch.softmax(part._dense_scores(x), -1)
    logs = manifold.log(x.unsqueeze(1).expand(50, 30, *manifold.point_shape),
                        part.atoms.unsqueeze(0).expand(50, 30, *manifold.point_shape))
    projection = manifold.exp(x, (w.unsqueeze(-1) * logs).sum(1))
    assert float(manifold.sq_dist(moved, projection).max()) < 1e-11  # SO(3): the distance of nearby rotations to ~1e-6


def test_small_eps_gives_the_semi_discrete_map():
    m = Circle()
    g = _gen(4)
    x, y = _wrapped(0.0, 0.5, 2000, g), _wrapped(2.5, 0.4, 2000, g)
    part = fit_entropic_potential(m, x, y, atoms=64, max_sources=2000, eps=0.02)
    z = _wrapped(0.0, 0.5, 500, g).double()
    s = part._dense_scores(z)
    top2 = torch.topk(s, 2, -1).values
    clear = (top2[:, 0] - top2[:, 1]) > 40  # away from the cells' boundaries (in units of eps)
    moved = m.exp(z, -m.riemannian_grad(part, z))
    argmin = part.atoms[s.argmax(-1)]
    assert int(clear.sum()) > 100
    assert float(m.sq_dist(moved[clear], argmin[clear]).max()) < 1e-20


@pytest.mark.parametrize("target", [(2.5, 0.4), (math.pi, 0.05)], ids=["shift", "contract"])
def test_circle_window_matches_the_sum_over_all_atoms(target):
    m = Circle()
    g = _gen(5)
    x, y = _wrapped(0.0, 1.0, 4000, g), _wrapped(*target, 4000, g)
    part = fit_entropic_potential(m, x, y, atoms=512, max_sources=4000, eps=16.0)
    assert part.window > 0
    z = torch.cat([m.random_uniform(3000, g), x[:1000]]).double()
    dense = -part.eps * torch.logsumexp(part._dense_scores(z), -1)
    assert float(((part(z) - dense) / part.eps).abs().max()) < 1e-6
    grad_window = m.riemannian_grad(part, z)
    part.window = 0
    torch.testing.assert_close(m.riemannian_grad(part, z), grad_window, atol=1e-9, rtol=0)


@pytest.mark.slow
def test_fit_transport_with_the_entropic_part_follows_a_split():
    """N(pi, 1) -> N(0, 0.08): the map contracts the circle onto a narrow target across its cut locus,
    splitting at pi. The networks alone miss it by orders of magnitude; phi with its entropic part does not."""
    pr = CircleQuantileProblem("contract", WrappedMixture((math.pi,), (1.0,)), WrappedMixture((0.0,), (0.08,)),
                               grid=1 << 16)
    g = _gen(6)
    p, q = pr.sample_source(3000, g), pr.sample_target(3000, g)
    fit = fit_transport(pr.manifold, p, q, iterations=200, compile=False, progress=False, entropic_network=False,
                        entropic_atoms=512)
    assert fit.phi.fixed_part is not None and not fit.phi.trains_network
    x, tx = pr.sample_pairs(20_000, _gen(7))
    s = score_map(pr.manifold, x, fit.forward(x), tx, pr.target_variance(1 << 17), pr.exact_cost())
    assert s.uvp < 30 and s.cost_ratio == pytest.approx(1.0, abs=0.02)
    assert fit.history["objective"][-1] == pytest.approx(pr.exact_cost(), rel=0.05)
    off = fit_transport(pr.manifold, p, q, iterations=10, compile=False, progress=False, entropic=False)
    assert off.phi.fixed_part is None


def test_entropic_settings_are_checked():
    from otm.manifolds import Euclidean

    assert uses_entropic(NetworkSettings(), Circle()) and not uses_entropic(NetworkSettings(), SO3())
    assert not uses_entropic(NetworkSettings(), Euclidean(dim=1))  # no exact solver there: no dual of every sample
    assert uses_entropic(NetworkSettings(entropic=True), SO3()) and not uses_entropic(NetworkSettings(entropic=False), Circle())
    for bad in ({"entropic": "yes"}, {"entropic_atoms": 1}, {"entropic_eps": 0.0}, {"entropic_network": 1}):
        with pytest.raises(ConfigError):
            NetworkSettings(**bad).check()


@pytest.mark.parametrize("compile", [False, pytest.param(True, marks=pytest.mark.slow)], ids=["eager", "compiled"])
def test_the_network_trains_on_top_of_the_part_when_asked(compile, monkeypatch):
    """entropic_network=true: phi-steps train the network alone (from 0), the part stays, J is finite.
    Compiled: traced by dynamo and AOT autograd (the part's buffers in the graph); inductor's code
    generation is tests/test_compiled.py's."""
    from otm.transport import compiled

    monkeypatch.setattr(compiled, "BACKEND", "aot_eager")
    monkeypatch.setattr(compiled, "_COMPILED", {})
    g = _gen(8)
    p, q = _wrapped(0.0, 0.5, 1500, g), _wrapped(2.5, 0.4, 1500, g)
    fit = fit_transport(Circle(), p, q, iterations=20, log_every=5, compile=compile, progress=False,
                        entropic_network=True, entropic_atoms=128, phi_batch_size=256)
    assert fit.phi.trains_network and fit.phi.fixed_part is not None and not fit.phi.network_only
    assert float(fit.phi.body.weights[-1].detach().abs().max()) > 0  # stepped away from its zero start
    assert all(math.isfinite(j) for j in fit.history["objective"])
    y = fit.forward(p[:100])
    assert bool(torch.isfinite(y).all())
