"""The known-map problems: the S1 quantile maps push P to Q and are optimal, the potential maps' gradients,
Hessian bounds and c-concavity, the cyclical-monotonicity check (and that it fails), and the UVP score."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from otm.transport.exact_solvers import circle_ot
from otm.manifolds import SE2, SO3, Circle, Euclidean, Torus
from otm.transport.known_maps import (CircleQuantileProblem, PotentialProblem, RandomFeaturePotential, WrappedMixture,
                                      angle_pairs, benchmark_cases, cyclical_monotonicity, riemannian_hessian_max,
                                      score_map)

W = WrappedMixture
TWO_PI = 2 * math.pi


def _gen(seed=0):
    return torch.Generator().manual_seed(seed)


@pytest.fixture(scope="module")
def circle_problems():
    return {
        "smooth": CircleQuantileProblem("smooth", W((0.0,), (0.8,), uniform=0.3), W((2.0,), (0.7,), uniform=0.5),
                                        grid=1 << 16),
        "jump": CircleQuantileProblem("jump", W((0.0,), (0.3,)), W((2.7,), (0.6,)), grid=1 << 16),
        "contract": CircleQuantileProblem("contract", W((math.pi,), (1.0,)), W((0.0,), (0.08,)), grid=1 << 16),
    }


def test_wrapped_mixture_cdf_is_the_integral_of_its_density_and_matches_samples():
    d = W((0.5, 4.0), (0.3, 1.5), (0.3, 0.5), uniform=0.2)
    theta = np.linspace(0, TWO_PI, 20001)
    dens = d.density(theta)
    integral = np.concatenate([[0], np.cumsum(0.5 * (dens[1:] + dens[:-1]) * np.diff(theta))])
    np.testing.assert_allclose(d.cdf(theta), integral, atol=1e-6)
    assert d.cdf(np.array([TWO_PI]))[0] == pytest.approx(1.0, abs=1e-12)
    x = np.sort(d.sample(100_000, _gen()).double().numpy())
    ks = np.abs(d.cdf(x) - (np.arange(x.size) + 0.5) / x.size).max()
    assert ks < 0.01


@pytest.mark.parametrize("name", ["smooth", "jump", "contract"])
def test_quantile_map_pushes_p_to_q(circle_problems, name):
    """T*(x) for 200k draws of P against Q's exact CDF (Kolmogorov-Smirnov), and against a huge sample of Q."""
    pr = circle_problems[name]
    x = pr.sample_source(200_000, _gen(1))
    y = np.sort(pr.optimal_map(x).double().numpy())
    emp = (np.arange(y.size) + 0.5) / y.size
    assert np.abs(pr.target.cdf(y) - emp).max() < 0.005
    big = np.sort(pr.sample_target(1_000_000, _gen(2)).double().numpy())
    assert np.abs(np.searchsorted(big, y) / big.size - emp).max() < 0.006
    # and the identity does not: the test can fail
    xs = np.sort(x.double().numpy())
    assert np.abs(pr.target.cdf(xs) - emp).max() > 0.2


@pytest.mark.slow
@pytest.mark.parametrize("name", ["smooth", "jump", "contract"])
def test_quantile_map_is_the_limit_of_the_exact_sample_maps(circle_problems, name):
    """The exact maps between 10^4 and 10^6 samples (otm.transport.exact_solvers) approach T*, in UVP and in cost.

    Where T* jumps the sample map misplaces the split by ~n^-1/2 of mass, so its UVP scatters: the
    median over three draws is compared."""
    pr = circle_problems[name]
    m = pr.manifold
    x, tx = pr.sample_pairs(50_000, _gen(3))
    var = pr.target_variance(1 << 18)
    uvp = {}
    for n in (10_000, 1_000_000):
        runs = []
        for seed in range(3):
            g = _gen(30 + seed)
            cost, fmap = circle_ot(pr.sample_source(n, g).double().numpy(), pr.sample_target(n, g).double().numpy())
            runs.append(score_map(m, x, torch.as_tensor(fmap(x.double().numpy())), tx, var, pr.exact_cost()).uvp)
            assert cost == pytest.approx(pr.exact_cost(), rel=0.05 if n == 10_000 else 5e-3)
        uvp[n] = float(np.median(runs))
    assert uvp[1_000_000] < 0.1 * uvp[10_000]
    assert uvp[1_000_000] < (0.01 if name == "smooth" else 2.0)
    assert pr.max_displacement <= math.pi + 1e-3  # an optimal plan moves along minimising geodesics


def test_quantile_cost_matches_monte_carlo(circle_problems):
    pr = circle_problems["jump"]
    mc = super(CircleQuantileProblem, pr).exact_cost(n=1 << 20)
    assert mc == pytest.approx(pr.exact_cost(), rel=3e-3)


def test_circle_variances_by_quadrature_match_closed_forms_and_monte_carlo(circle_problems):
    uniform = CircleQuantileProblem("u", W((), (), (), uniform=1.0), W((1.0,), (0.01,)), grid=1 << 12)
    assert uniform.source_variance() == pytest.approx(math.pi ** 2 / 6, rel=1e-9)   # E d^2 / 2 of uniform pairs
    assert uniform.target_variance() == pytest.approx(1e-4, rel=1e-5)              # narrow: the line's s^2
    for pr in circle_problems.values():
        for quadrature, mc in ((pr.target_variance(), super(CircleQuantileProblem, pr).target_variance(1 << 20)),
                               (pr.source_variance(), super(CircleQuantileProblem, pr).source_variance(1 << 20))):
            assert mc == pytest.approx(quadrature, rel=1e-2)


@pytest.mark.parametrize("manifold", [Circle(), SE2(), SO3(), Torus(dim=3), Euclidean(dim=4)],
                         ids=lambda m: type(m).__name__)
def test_potential_gradient_matches_finite_differences(manifold):
    pot = RandomFeaturePotential(manifold, scale=0.5, features=6, frequency=1.5, seed=7, linear=0.8)
    x = manifold.random_uniform(50, _gen(4)).double()
    grad = pot.gradient(x)
    h = 1e-5
    metric = manifold.metric_diag().double()
    for i in range(manifold.tangent_dim):
        e = torch.zeros(x.shape[0], manifold.tangent_dim, dtype=torch.float64)
        e[:, i] = h
        fd = (pot(manifold.exp(x, e)) - pot(manifold.exp(x, -e))) / (2 * h) / metric[i]
        torch.testing.assert_close(grad[:, i], fd, atol=1e-6, rtol=1e-5)


@pytest.mark.parametrize("manifold", [Circle(), SE2(), Torus(dim=3), Euclidean(dim=4)], ids=lambda m: type(m).__name__)
def test_hessian_bound_bounds_the_sampled_hessian(manifold):
    assert angle_pairs(manifold) is not None
    pot = RandomFeaturePotential(manifold, scale=0.4, features=8, frequency=2.0, seed=8, linear=1.0)
    x = manifold.random_uniform(4000, _gen(5))
    x = manifold.exp(x, 0.5 * torch.randn(4000, manifold.tangent_dim, generator=_gen(6)))  # past [-1, 1] on R^n
    hmax = riemannian_hessian_max(manifold, pot, x)
    assert float(hmax.max()) <= pot.hessian_bound() + 1e-9
    assert float(hmax.max()) > 0.2 * pot.hessian_bound()  # and not uselessly loose
    assert RandomFeaturePotential(SO3(), 0.1).hessian_bound() is None


def test_benchmark_cases_are_certified():
    """The flat potential cases have a Hessian bound < 1 (c-concave); every case builds."""
    for name, case in benchmark_cases().items():
        if name.startswith("s1"):
            continue
        pr = case.build()
        bound = pr.potential.hessian_bound()
        if bound is not None:
            assert bound < 1.0, name
        else:  # SO(3): sampled Hessians well inside the c-concave range
            x = pr.manifold.random_uniform(2000, _gen(7))
            assert float(riemannian_hessian_max(pr.manifold, pr.potential, x).max()) < 0.9, name


# the potential maps; the S1 quantile maps are checked on the fixture's smaller grids below
@pytest.mark.slow
@pytest.mark.parametrize("name", [n for n, c in benchmark_cases().items() if c.kind == "smooth"
                                  and not n.startswith("s1")])
def test_optimal_maps_pass_the_cyclical_monotonicity_check(name):
    pr = benchmark_cases()[name].build()
    x = pr.sample_source(4000, _gen(8))
    check = cyclical_monotonicity(pr.manifold, pr.optimal_map, x, _gen(9), cycles=2000)
    assert check.passed, (name, check)


@pytest.mark.parametrize("name", ["smooth", "jump", "contract"])
def test_the_check_passes_quantile_maps_and_rejects_a_wrong_shift(circle_problems, name):
    """T* with another shift still pushes P to Q (a rotation of the quantiles) but is not optimal."""
    pr = circle_problems[name]
    x = pr.sample_source(5000, _gen(10))
    assert cyclical_monotonicity(pr.manifold, pr.optimal_map, x, _gen(11), cycles=5000).passed

    def shifted(z):
        u = pr.source.cdf(z.double().numpy())
        return torch.as_tensor(np.remainder(pr._g_inv(u - pr.shift - 0.15), TWO_PI))

    bad = cyclical_monotonicity(pr.manifold, shifted, x, _gen(11), cycles=5000)
    assert not bad.passed and bad.violations > 1e-3


@pytest.mark.parametrize("manifold", [Torus(dim=2), SE2(), SO3(), Euclidean(dim=3)], ids=lambda m: type(m).__name__)
def test_the_check_separates_small_from_large_potentials(manifold):
    """Small coefficients pass; scaled up until the Hessian passes I, the same potential fails."""
    x = manifold.random_uniform(4000, _gen(12))
    if isinstance(manifold, Euclidean):
        x = 0.8 * torch.randn(4000, 3, generator=_gen(12))
    results = {}
    for label, scale in (("small", 0.1), ("large", 3.0)):
        pot = RandomFeaturePotential(manifold, scale=scale, features=8, frequency=2.0, seed=13)
        pr = PotentialProblem(label, manifold, lambda n, g: x[:n], pot)
        hmax = float(riemannian_hessian_max(manifold, pot, x[:2000]).max())
        check = cyclical_monotonicity(manifold, pr.optimal_map, x, _gen(14), cycles=4000)
        results[label] = (hmax, check)
    assert results["small"][0] < 1 and results["small"][1].passed
    assert results["large"][0] > 1 and not results["large"][1].passed


def test_target_variance_is_the_covariance_trace_on_rn():
    m = Euclidean(dim=3)
    scale = torch.tensor([0.5, 1.0, 2.0])
    pr = PotentialProblem("gauss", m, lambda n, g: scale * torch.randn(n, 3, generator=g),
                          RandomFeaturePotential(m, scale=0.0))  # phi = 0: Q = P
    assert pr.target_variance(1 << 20) == pytest.approx(float(scale.square().sum()), rel=5e-3)


def test_scores_of_trivial_maps(circle_problems):
    pr = circle_problems["smooth"]
    m = pr.manifold
    x, tx = pr.sample_pairs(100_000, _gen(15))
    var, cost = pr.target_variance(1 << 19), pr.exact_cost()
    perfect = score_map(m, x, tx, tx, var, cost)
    assert perfect.uvp == pytest.approx(0.0, abs=1e-6) and perfect.cost_ratio == pytest.approx(1.0, rel=1e-2)
    # an independent target draw: E d(Y, T*x)^2 = E d(Y, Y')^2 = 2 Var(Q), so 200%
    assert score_map(m, x, pr.sample_target(100_000, _gen(16)), tx, var, cost).uvp == pytest.approx(200.0, rel=0.02)
    ident = score_map(m, x, x, tx, var, cost)
    assert ident.uvp == pytest.approx(100 * 2 * cost / var, rel=0.01) and ident.cost_ratio == 0.0


def test_a_runs_own_circle_distributions_get_their_optimal_map():
    """otm train's P and Q (Gaussian, uniform, mixtures; otm.distributions) as densities: the same law
    (CDF against samples), and the quantile map of the pair; SO(3) has no known map."""
    from otm.distributions import build_distribution
    from otm.manifolds import SO3
    from otm.transport.known_maps import known_problem, uvp_scores, wrapped_mixture

    m = Circle()
    p = build_distribution(m, {"kind": "uniform"}, "source")
    q = build_distribution(m, {"kind": "mixture", "components": {
        "a": {"kind": "gaussian", "mean": 0.0, "scale": 1.0, "weight": 0.25},
        "b": {"kind": "gaussian", "mean": 3.0, "scale": 0.3, "weight": 0.75}}}, "target")
    dist = wrapped_mixture(q)
    draws = np.sort(q.sample(200_000, torch.Generator().manual_seed(0)).double().numpy())
    ks = np.abs(dist.cdf(draws) - (np.arange(draws.size) + 0.5) / draws.size).max()
    assert ks < 0.005   # ~1.36 / sqrt(n) at 95%: 0.003
    problem = known_problem(m, p, q)
    scores = uvp_scores(problem, problem.optimal_map, lambda y: y, 20_000, torch.Generator().manual_seed(1))
    assert scores["uvp_forward"] == 0 and scores["uvp_backward"] > 10   # T* itself; the identity is far off
    assert known_problem(SO3(), p, q) is None
    assert wrapped_mixture(build_distribution(m, {"kind": "loop"}, "source")) is None


@pytest.mark.slow
def test_the_map_benchmark_script_scores_every_map_and_reuses_its_results(tmp_path):
    """scripts/map_benchmark.py on one small case: a row per map, the bars, and a rerun that trains nothing."""
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "scripts" / "map_benchmark.py"
    args = [sys.executable, str(script), "--cases", "s1_jump", "--n-train", "600", "--n-eval", "2000",
            "--maps", "gradient", "backward", "semi_discrete", "empirical", "identity", "--json",
            str(tmp_path / "r.jsonl"), "--docs", str(tmp_path / "page.md"), "--", "iterations=30",
            "phi_batch_size=128"]
    first = subprocess.run(args, capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert first.returncode == 0, first.stderr[-2000:]
    page = (tmp_path / "page.md").read_text()
    for label in ("gradient", "backward", "semi_discrete", "empirical", "identity"):
        assert f"| s1_jump (seed 0) | jump | {label} |" in page, label
    assert "UVP <= 2 x empirical + 1" in page and "UVP <= semi_discrete" in page
    again = subprocess.run(args, capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert again.returncode == 0 and "the result in" in again.stderr and "trained to" not in again.stderr
    assert "1 of the 1 results were taken from earlier runs" in (tmp_path / "page.md").read_text()
    assert len((tmp_path / "r.jsonl").read_text().splitlines()) == 1


def test_the_map_benchmark_summarises_a_case_over_its_seeds():
    """The over-seeds table: each case's mean UVPs, the paired difference and the seeds the learned map won."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    from map_benchmark import over_seeds

    def result(case, seed, learned, semi):
        return {"case": case, "seed": seed, "maps": {"gradient": {"uvp": learned}, "semi_discrete": {"uvp": semi}}}

    rows = over_seeds([result("a", 0, 6.0, 20.0), result("a", 1, 8.0, 4.0), result("b", 0, 1.0, 2.0)])
    lines = rows.splitlines()
    assert len(lines) == 3        # case b has one seed: no row
    row = lines[2]
    assert row.startswith("| a | 0, 1 | 7.000 [") and "| 12.000 [" in row and "| -5.000 [" in row
    assert row.endswith("| 1 of 2 |")
    assert over_seeds([result("b", 0, 1.0, 2.0)]) == ""
