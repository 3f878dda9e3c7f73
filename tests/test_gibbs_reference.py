"""The coupled torus's reference: Gibbs draws of each angle's path, against exact grid posteriors."""

from __future__ import annotations

import math

import pytest
import torch

from otm.filtering import make_filters
from otm.filtering.gibbs_reference import PathGibbsFilter, wrapped_normal_log
from otm.filtering.grid import ProductGridFilter
from otm.filtering.models import CircleRangeSensor, TorusRangeSensor
from otm.manifolds.circle import TWO_PI

G = torch.Generator


def run(f, model, sim, ticks):
    f.start(model, sim, G().manual_seed(3))
    for t in range(ticks):
        f.predict(sim.inputs[:, t])
        f.update(sim.observations[:, t])
    return f


def moments(theta: torch.Tensor) -> torch.Tensor:
    """Per run, the mean of cos and sin of every angle and of every pair's difference: (K, features),
    and the features themselves (K, n, features) for their Monte-Carlo error."""
    d = theta.shape[-1]
    i, j = torch.triu_indices(d, d, 1)
    diff = theta[..., i] - theta[..., j]
    return torch.cat([theta.cos(), theta.sin(), diff.cos(), diff.sin()], -1)


def agree(chains: torch.Tensor, exact_mean: torch.Tensor, sigmas: float = 5.0) -> None:
    """The chains' moments within ``sigmas`` Monte-Carlo standard errors (and 0.01) of the exact ones."""
    feat = moments(chains.double())
    mean, se = feat.mean(1), feat.std(1) / math.sqrt(feat.shape[1])
    gap = (mean - exact_mean).abs()
    assert bool((gap < sigmas * se + 0.01).all()), (gap / se).max()


def test_without_coupling_one_sweep_draws_the_product_grid_posterior():
    model = TorusRangeSensor(dim=3, coupling=0.0)
    sim = model.simulate(3, 5, G().manual_seed(11))
    gibbs = run(PathGibbsFilter(800, sweeps=1), model, sim, 5)
    exact = run(ProductGridFilter(n_grid=2048), model, sim, 5)
    agree(gibbs.x, moments(exact.posterior_draws(200_000, G().manual_seed(1))).mean(1))


def joint_grid_posterior(model: TorusRangeSensor, sim, ticks: int, cells: int) -> torch.Tensor:
    """The exact filter of two coupled angles on a cells x cells grid: each step every cell's mass goes to
    its mean (split bilinearly), is spread by the process noise (a 2-D circular convolution) and weighed
    by the readings. (K, cells, cells)."""
    k = sim.runs
    a = torch.arange(cells, dtype=torch.float64) * (TWO_PI / cells)
    t1, t2 = torch.meshgrid(a, a, indexing="ij")
    pts = torch.stack([t1, t2], -1).reshape(1, -1, 2).expand(k, -1, -1)
    kern1 = torch.softmax(wrapped_normal_log(a, model.process_std), -1)
    kern = torch.fft.rfft2(kern1[:, None] * kern1[None, :])
    p = torch.full((k, cells * cells), 1.0 / cells ** 2, dtype=torch.float64)
    for t in range(ticks):
        q = torch.remainder(model.transition_mean(pts, sim.inputs[:, t].double()), TWO_PI) * (cells / TWO_PI)
        lo = torch.floor(q)
        fr = q - lo
        lo = lo.long() % cells
        out = torch.zeros_like(p)
        for di in (0, 1):
            for dj in (0, 1):
                w = (fr[..., 0] if di else 1 - fr[..., 0]) * (fr[..., 1] if dj else 1 - fr[..., 1])
                idx = ((lo[..., 0] + di) % cells) * cells + (lo[..., 1] + dj) % cells
                out.scatter_add_(-1, idx, p * w)
        p = torch.fft.irfft2(torch.fft.rfft2(out.reshape(k, cells, cells)) * kern, s=(cells, cells)).reshape(k, -1)
        logp = p.clamp_min(1e-300).log() + model.angle_log_likelihoods(sim.observations[:, t], pts).sum(-1).double()
        p = torch.softmax(logp, -1)
    return p, pts


@pytest.mark.slow
def test_with_coupling_the_sweeps_draw_the_joint_grid_posterior_of_two_angles():
    model = TorusRangeSensor(dim=2, coupling=0.3)
    sim = model.simulate(3, 4, G().manual_seed(5))
    gibbs = run(PathGibbsFilter(1500, sweeps=2), model, sim, 4)
    p, pts = joint_grid_posterior(model, sim, 4, 256)
    exact = (p[..., None] * moments(pts)).sum(1)
    agree(gibbs.x, exact)
    # a product of the angles' own filters is not that posterior: the coupling correlates the angles
    independent = moments(torch.stack([gibbs.x[:, torch.randperm(1500, generator=G().manual_seed(0)), 0],
                                       gibbs.x[..., 1]], -1).double()).mean(1)
    assert float((independent - exact).abs().max()) > 0.05


@pytest.mark.slow
def test_the_annealed_rebuild_draws_the_joint_grid_posterior_of_two_angles():
    model = TorusRangeSensor(dim=2, coupling=0.3)
    sim = model.simulate(2, 3, G().manual_seed(5))
    gibbs = run(PathGibbsFilter(400, sweeps=1, n_grid=64, anneal_ticks=[3]), model, sim, 3)
    # the chains were drawn afresh, by more than one step of the coupling, and only at tick 3
    assert list(gibbs.anneal_stages) == [3] and gibbs.anneal_stages[3] > 1
    p, pts = joint_grid_posterior(model, sim, 3, 256)
    agree(gibbs.x, (p[..., None] * moments(pts)).sum(1))


def test_the_annealed_rebuild_needs_whole_paths_and_the_models_coupling_hook():
    with pytest.raises(ValueError, match="window"):
        PathGibbsFilter(10, window=4, anneal_ticks=[1, 5])
    model = TorusRangeSensor(dim=3, coupling=0.3)
    assert PathGibbsFilter(10, anneal_ticks=[2]).supports(model) is None
    assert model.with_coupling(0.5).coupling == pytest.approx(0.15)
    assert all(d.numel() == 0 for d in PathGibbsFilter._dependents(model.with_coupling(0.0)))

    class NoHook(TorusRangeSensor):
        with_coupling = None
    assert "with_coupling" in PathGibbsFilter(10, anneal_ticks=[2]).supports(NoHook(dim=3, coupling=0.3))
    assert PathGibbsFilter(10).supports(NoHook(dim=3, coupling=0.3)) is None
    fs = make_filters(["gibbs_reference"], filter={"reference_chains": 30, "reference_anneal": True,
                                                   "ed_ticks": [1, 5]})
    assert fs["gibbs_reference"].anneal_ticks == [1, 5]


def test_the_reference_checks_its_hooks_and_finds_which_angles_a_move_couples():
    assert "gibbs_angles" in PathGibbsFilter(10).supports(CircleRangeSensor())
    f = PathGibbsFilter(10)
    assert [d.tolist() for d in f._dependents(TorusRangeSensor(dim=5, coupling=0.2))] == [
        [1, 4], [0, 2], [1, 3], [2, 4], [0, 3]]
    assert all(d.numel() == 0 for d in f._dependents(TorusRangeSensor(dim=3, coupling=0.0)))


def test_the_long_reference_has_twice_the_chains_and_sweeps():
    fs = make_filters(["gibbs_reference", "gibbs_reference_long"],
                      filter={"reference_chains": 30, "reference_sweeps": 3})
    assert (fs["gibbs_reference"].n, fs["gibbs_reference"].sweeps) == (30, 3)
    assert (fs["gibbs_reference_long"].n, fs["gibbs_reference_long"].sweeps) == (60, 6)


@pytest.mark.slow
def test_past_its_window_the_path_keeps_an_anchor_and_the_posterior():
    model = TorusRangeSensor(dim=2, coupling=0.0)
    sim = model.simulate(3, 8, G().manual_seed(2))
    gibbs = run(PathGibbsFilter(800, window=2), model, sim, 8)
    assert gibbs.anchored and gibbs.path.shape[2] == 4 and len(gibbs.inputs) == len(gibbs.readings) == 3
    exact = run(ProductGridFilter(n_grid=2048), model, sim, 8)
    agree(gibbs.x, moments(exact.posterior_draws(200_000, G().manual_seed(1))).mean(1))


def test_a_class_of_angles_drawn_at_once_draws_what_one_by_one_draws():
    model = TorusRangeSensor(dim=6, coupling=0.4)
    f = PathGibbsFilter(20)
    assert sorted(c.tolist() for c in f._classes(f._dependents(model))) == [[0, 3], [1, 4], [2, 5]]
    sim = model.simulate(1, 3, G().manual_seed(4))
    f = run(f, model, sim, 3)
    # every chain the same path: each draw below is from one conditional, its moments a mean over chains
    same = f.path[:, :1].expand(-1, 6000, -1, -1).clone()
    together, apart = same.clone(), same.clone()
    f._draw_angle_paths(together, torch.tensor([0, 3]), f.window)
    f._draw_angle_paths(apart, torch.tensor([0]), f.window)
    f._draw_angle_paths(apart, torch.tensor([3]), f.window)
    a, b = together[..., [0, 3]], apart[..., [0, 3]]
    assert torch.equal(together[..., [1, 2, 4, 5]], same[..., [1, 2, 4, 5]])
    fa = torch.cat([a.cos(), a.sin()], -1).flatten(2)
    fb = torch.cat([b.cos(), b.sin()], -1).flatten(2)
    se = ((fa.var(1) + fb.var(1)) / fa.shape[1]).sqrt()
    assert bool(((fa.mean(1) - fb.mean(1)).abs() < 5 * se + 1e-3).all())
    # and the draws move: the conditional is not the point they started from
    assert float((a - same[..., [0, 3]]).abs().mean()) > 0.01
