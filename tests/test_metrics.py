"""Energy distance, noise floor, transport cost and map error."""

import math

import pytest
import torch

from otm import metrics
from otm.manifolds import SE2, SO3, Circle, Euclidean, Torus

MANIFOLDS = [Circle(), SE2(), SO3(), Torus(2), Euclidean(2)]


def dense_energy(manifold, x, y):
    ex, ey = manifold.embed(x.double()), manifold.embed(y.double())
    ex, ey = ex.reshape(len(x), -1), ey.reshape(len(y), -1)

    def mean_dist(a, b):
        return (a[:, None] - b[None]).norm(dim=-1).mean()

    return float(2 * mean_dist(ex, ey) - mean_dist(ex, ex) - mean_dist(ey, ey))


def shifted(manifold, z, amount):
    """z moved by exp along a fixed tangent direction."""
    v = torch.zeros(manifold.tangent_dim)
    v[-1] = amount
    return manifold.exp(z, v.expand(len(z), -1))


@pytest.mark.parametrize("manifold", MANIFOLDS, ids=repr)
def test_energy_distance_matches_dense_and_is_symmetric(manifold):
    g = torch.Generator().manual_seed(0)
    x = manifold.random_uniform(150, generator=g)
    y = shifted(manifold, manifold.random_uniform(110, generator=g), 0.7)
    ed = metrics.energy_distance(manifold, x, y, chunk=32)
    assert ed == pytest.approx(dense_energy(manifold, x, y), rel=1e-9, abs=1e-12)
    assert metrics.energy_distance(manifold, y, x, chunk=32) == pytest.approx(ed, rel=1e-9, abs=1e-12)


def test_generic_tiles_equal_circle_formula():
    # the tiled generic path and the O(n log n) circle path on the same points
    g = torch.Generator().manual_seed(1)
    c = Circle()
    x = torch.remainder(torch.randn(300, generator=g), 2 * math.pi)
    y = c.random_uniform(200, generator=g)
    ex, ey = c.embed(x.double()), c.embed(y.double())
    fast = metrics.fast_pair_sum(c)
    assert fast is not None
    assert metrics._pair_sum(ex, ey, 64) == pytest.approx(fast(c, x, y), rel=1e-12)
    assert metrics._pair_sum(ex, ex, 64, same=True) == pytest.approx(fast(c, x, x), rel=1e-12)
    assert fast(c, x, y) == metrics.circle_chordal_pair_sum(x, y)


class _MyCircle(Circle):
    """A subclass: inherits the circle's closed form through the registry's MRO lookup."""


def test_pair_sum_registry_lookup_is_by_class_mro():
    assert metrics.fast_pair_sum(Circle()) is metrics.FAST_PAIR_SUMS[Circle]
    assert metrics.fast_pair_sum(_MyCircle()) is metrics.FAST_PAIR_SUMS[Circle]
    for m in (SE2(), SO3(), Torus(2), Euclidean(2)):
        assert metrics.fast_pair_sum(m) is None


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_circle_closed_form_gives_the_tiled_numbers(monkeypatch, dtype):
    # energy distance and noise floor through the registry entry vs with it removed (tiled sums)
    g = torch.Generator().manual_seed(7)
    c = Circle()
    x = torch.remainder(0.8 * torch.randn(120, generator=g), 2 * math.pi).to(dtype)
    y = c.random_uniform(90, generator=g).to(dtype)
    ed_fast = metrics.energy_distance(c, x, y, chunk=32)
    floor_fast = metrics.noise_floor(c, lambda k: x[:k], 100, repeats=2)
    monkeypatch.delitem(metrics.FAST_PAIR_SUMS, Circle)
    assert metrics.fast_pair_sum(c) is None
    assert metrics.energy_distance(c, x, y, chunk=32) == pytest.approx(ed_fast, rel=1e-10, abs=1e-13)
    assert metrics.noise_floor(c, lambda k: x[:k], 100, repeats=2) == pytest.approx(floor_fast, rel=1e-5)


@pytest.mark.parametrize("manifold", MANIFOLDS, ids=repr)
def test_energy_distance_zero_for_identical_and_grows_with_shift(manifold):
    g = torch.Generator().manual_seed(2)
    x = manifold.random_uniform(200, generator=g)
    if isinstance(manifold, Circle):  # uniform is rotation invariant: use a bump
        x = torch.remainder(0.5 * torch.randn(200, generator=g), 2 * math.pi)
    elif isinstance(manifold, SO3):
        x = manifold.exp(manifold.origin().expand(200, 3, 3), 0.3 * torch.randn(200, 3, generator=g))
    else:
        x = manifold.exp(manifold.origin().expand(200, -1), 0.3 * torch.randn(200, manifold.tangent_dim, generator=g))
    assert metrics.energy_distance(manifold, x, x.clone(), chunk=64) == pytest.approx(0.0, abs=1e-12)
    eds = [metrics.energy_distance(manifold, x, shifted(manifold, x, s), chunk=64) for s in (0.2, 0.5, 1.0)]
    assert 0 < eds[0] < eds[1] < eds[2]


def test_energy_distance_large_n_is_quick():
    # circle: the O(n log n) path; the cross term of the generic tiles also at this size
    g = torch.Generator().manual_seed(3)
    c = Circle()
    x = c.random_uniform(100_000, generator=g)
    y = torch.remainder(torch.randn(2_000, generator=g), 2 * math.pi)
    ed = metrics.energy_distance(c, x, y)
    assert math.isfinite(ed) and ed > 0.01
    pair = metrics._pair_sum(c.embed(x.double()), c.embed(y.double()), 2048)
    assert pair == pytest.approx(metrics.circle_chordal_pair_sum(x, y), rel=1e-10)


def test_noise_floor_positive_and_shrinks_like_one_over_n():
    c = Circle()
    g = torch.Generator().manual_seed(4)

    def sample(k):
        return c.random_uniform(k, generator=g)

    small = metrics.noise_floor(c, sample, 100, repeats=20)
    large = metrics.noise_floor(c, sample, 1600, repeats=20)
    assert small > 0 and large > 0
    assert 8 < small / large < 32  # 16 for exact 1/n
    # E = 2 E|X - X'| / n, with E|X - X'| = 4 / pi for uniform points on the unit circle
    assert 1600 * large == pytest.approx(8 / math.pi, rel=0.4)


def test_noise_floor_generic_manifold():
    m = SE2()
    g = torch.Generator().manual_seed(5)
    floor = metrics.noise_floor(m, lambda k: m.random_uniform(k, generator=g), 200, repeats=3)
    assert 0 < floor < 0.1


def test_transport_cost_and_rms_error():
    c = Circle()
    x = torch.tensor([0.1, 6.2, 3.0], dtype=torch.float64)
    y = torch.tensor([0.3, 0.1, 3.0], dtype=torch.float64)  # moves 0.2, 2pi - 6.1 (wraps), 0
    d = torch.tensor([0.2, 2 * math.pi - 6.1, 0.0], dtype=torch.float64)
    assert metrics.transport_cost(c, x, y) == pytest.approx(float(0.5 * (d * d).mean()), rel=1e-12)
    assert metrics.rms_geodesic_error(c, x, y) == pytest.approx(float((d * d).mean().sqrt()), rel=1e-12)
    assert metrics.rms_geodesic_error(c, x, x) == pytest.approx(0.0, abs=1e-12)


def test_transport_cost_so3_rotation_angle():
    m = SO3()
    z = m.random_uniform(5, generator=torch.Generator().manual_seed(6))
    w = m.exp(z, torch.tensor([0.0, 0.0, 0.4]).expand(5, 3))
    # d = sqrt(2) * angle, so 0.5 d^2 = angle^2
    assert metrics.transport_cost(m, z, w) == pytest.approx(0.16, rel=1e-5)
    assert metrics.rms_geodesic_error(m, z, w) == pytest.approx(math.sqrt(2) * 0.4, rel=1e-5)


def test_kuiper_two_sample_statistic():
    import math

    from otm.metrics import kuiper_two_sample
    g = torch.Generator().manual_seed(0)
    a = torch.remainder(0.5 * torch.randn(3000, generator=g), 2 * math.pi)
    b = torch.remainder(0.5 * torch.randn(3000, generator=g), 2 * math.pi)
    v, p = kuiper_two_sample(a, b)
    assert p > 0.01
    # the statistic does not depend on where the circle is cut
    v_turned, _ = kuiper_two_sample(torch.remainder(a + 3.0, 2 * math.pi), torch.remainder(b + 3.0, 2 * math.pi))
    assert v_turned == pytest.approx(v, abs=1e-12)
    # a posterior with tails too light (the same centre, 0.8 of the spread) is rejected
    _, p_light = kuiper_two_sample(torch.remainder(0.4 * torch.randn(3000, generator=g), 2 * math.pi), b)
    assert p_light < 1e-3
    # V of two disjoint samples is 1
    assert kuiper_two_sample(torch.full((10,), 1.0), torch.full((10,), 2.0))[0] == pytest.approx(1.0)


def test_the_dawid_sebastiani_score_is_its_closed_form_and_prefers_the_calibrated_cloud():
    g = torch.Generator().manual_seed(3)
    mean, std = torch.tensor([1.0, 0.0]), torch.tensor([1.0, 2.0])
    cloud = (torch.randn(3, 40_000, 2, generator=g) * std + mean).double()
    truth = torch.tensor([[0.0, 0.0], [1.0, 1.0], [2.0, -2.0]], dtype=torch.float64)
    want = 2 * std.log().sum() + (((truth - mean) / std) ** 2).sum(-1)
    torch.testing.assert_close(metrics.dawid_sebastiani_scores(Euclidean(2), cloud, truth), want.double(),
                               rtol=0, atol=0.05)
    # on the circle the chart is at the cloud's mean: a cloud across the cut scores as its unwrapped copy
    c = Circle()
    around = 0.3 * torch.randn(2, 20_000, generator=g).double()
    t = torch.tensor([0.2, -0.4], dtype=torch.float64)
    torch.testing.assert_close(metrics.dawid_sebastiani_scores(c, c.wrap(around), c.wrap(t)),
                               metrics.dawid_sebastiani_scores(Euclidean(1), around[..., None], t[:, None]),
                               rtol=0, atol=1e-6)
    # proper: truths drawn from N(0, 1) score best, on average, under the cloud of that spread
    truths = torch.randn(2000, 1, generator=g).double()
    base = torch.randn(1, 4000, 1, generator=g).double().expand(2000, -1, -1)
    score = {s: float(metrics.dawid_sebastiani_scores(Euclidean(1), s * base, truths).mean()) for s in (0.5, 1, 2)}
    assert score[1] < score[0.5] and score[1] < score[2], score
