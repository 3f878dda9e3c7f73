"""Sample-based metrics: energy distance, its noise floor, transport cost, map error.

All pairwise sums are tiled (no n x n matrix is ever held) and accumulated in float64,
on the device of the inputs. A manifold class with a closed-form chordal pair sum has an
entry in :data:`FAST_PAIR_SUMS` (looked up through the class MRO, so subclasses inherit
it); every other manifold uses the tiled sum on ``manifold.embed``.
"""

from __future__ import annotations

import math
from typing import Callable

import torch

from otm import stopping
from otm.manifolds import Circle, Manifold
from otm.registry import Registry

#: ``pair_sum(manifold, a, b) -> sum_ij |embed(a_i) - embed(b_j)|`` (a float, in float64)
PairSum = Callable[[Manifold, torch.Tensor, torch.Tensor], float]

#: manifold class -> closed-form chordal pair sum (``@FAST_PAIR_SUMS.register(cls)``)
FAST_PAIR_SUMS: Registry[PairSum] = Registry("closed-form pair sum")


def fast_pair_sum(manifold) -> PairSum | None:
    """The registered closed-form pair sum of the manifold's class (nearest in its MRO), or None."""
    return FAST_PAIR_SUMS.lookup(manifold)


def circle_chordal_pair_sum(a: torch.Tensor, b: torch.Tensor) -> float:
    """sum_ij |e^{i a_i} - e^{i b_j}| = sum_ij 2 |sin((a_i - b_j) / 2)| in O((n + m) log m).

    For angles in [0, 2pi) with a >= b, sin((a - b)/2) >= 0 equals Im(e^{ia/2} e^{-ib/2}),
    so with b sorted each a_i needs only prefix sums of e^{-ib/2} and e^{ib/2}.
    """
    a = torch.remainder(a.double(), 2 * math.pi)
    b = torch.remainder(b.double(), 2 * math.pi).sort().values
    k = torch.searchsorted(b, a, right=True)  # number of b_j <= a_i
    zero = torch.zeros(1, dtype=torch.float64, device=b.device)
    cb, sb = torch.cos(0.5 * b), torch.sin(0.5 * b)
    pc, ps = torch.cat([zero, cb.cumsum(0)]), torch.cat([zero, sb.cumsum(0)])
    ca, sa = torch.cos(0.5 * a), torch.sin(0.5 * a)
    # b_j <= a_i: Im(e^{ia/2} sum e^{-ib/2}) = sa * sum cb - ca * sum sb
    below = sa * pc[k] - ca * ps[k]
    # b_j > a_i: Im(e^{ib/2} e^{-ia/2}) summed = ca * sum sb - sa * sum cb over the rest
    above = ca * (ps[-1] - ps[k]) - sa * (pc[-1] - pc[k])
    return float(2.0 * (below + above).sum())


@FAST_PAIR_SUMS.register(Circle)
def _circle_pair_sum(manifold: Circle, a: torch.Tensor, b: torch.Tensor) -> float:
    return circle_chordal_pair_sum(a, b)


#: ``test(manifold, x, y) -> {name: value}``: a two-sample goodness-of-fit statistic and its p-value
GoodnessOfFit = Callable[[Manifold, torch.Tensor, torch.Tensor], dict]

#: manifold class -> its two-sample goodness-of-fit test (``@GOODNESS_OF_FIT.register(cls)``)
GOODNESS_OF_FIT: Registry[GoodnessOfFit] = Registry("goodness-of-fit test")


def goodness_of_fit(manifold) -> GoodnessOfFit | None:
    """The registered two-sample test of the manifold's class (nearest in its MRO), or None."""
    return GOODNESS_OF_FIT.lookup(manifold)


def kuiper_two_sample(a: torch.Tensor, b: torch.Tensor) -> tuple[float, float]:
    """Kuiper's two-sample statistic V = max(F_a - F_b) + max(F_b - F_a) of angles, and its asymptotic p-value.

    V does not depend on where the circle is cut, which makes it the circular Kolmogorov-Smirnov test.
    p from Kuiper's series Q(lam) = 2 sum_j (4 j^2 lam^2 - 1) exp(-2 j^2 lam^2) with Stephens'
    correction lam = (sqrt(n_e) + 0.155 + 0.24 / sqrt(n_e)) V, n_e = n m / (n + m).
    """
    a = torch.remainder(a.double().reshape(-1), 2 * math.pi).sort().values
    b = torch.remainder(b.double().reshape(-1), 2 * math.pi).sort().values
    both = torch.cat([a, b])
    fa = torch.searchsorted(a, both, right=True).double() / a.numel()
    fb = torch.searchsorted(b, both, right=True).double() / b.numel()
    v = float((fa - fb).max().clamp_min(0) + (fb - fa).max().clamp_min(0))
    ne = a.numel() * b.numel() / (a.numel() + b.numel())
    lam = (math.sqrt(ne) + 0.155 + 0.24 / math.sqrt(ne)) * v
    if lam < 0.4:  # the series converges badly there, and Q is 1 to 9 digits
        return v, 1.0
    j = torch.arange(1, 101, dtype=torch.float64)
    p = float(2 * ((4 * j ** 2 * lam ** 2 - 1) * torch.exp(-2 * j ** 2 * lam ** 2)).sum())
    return v, min(max(p, 0.0), 1.0)


@GOODNESS_OF_FIT.register(Circle)
def _circle_kuiper(manifold: Circle, x: torch.Tensor, y: torch.Tensor) -> dict:
    v, p = kuiper_two_sample(x, y)
    return {"kuiper": v, "kuiper_p": p}


# at most this many pairwise distances per tile (32 MiB of float64)
_TILE = 1 << 22


def _pair_sum(ex: torch.Tensor, ey: torch.Tensor, chunk: int, same: bool = False) -> float:
    """sum_ij |ex_i - ey_j| over tiles; with same=True (ex is ey) only tiles j >= i, doubled."""
    n, m = ex.shape[0], ey.shape[0]
    rows = max(1, min(chunk, n))
    cols = max(rows, _TILE // rows) if not same else rows
    total = torch.zeros((), dtype=torch.float64, device=ex.device)
    for i in range(0, n, rows):
        a = ex[i:i + rows]
        for j in range(i if same else 0, m, cols):
            # explicit differences, not the |a|^2 + |b|^2 - 2ab expansion: that one loses
            # ~1e-8 on near pairs, which biases the small energy distances we care about
            d = torch.cdist(a, ey[j:j + cols], compute_mode="donot_use_mm_for_euclid_dist").sum()
            total += d if (not same or j == i) else 2.0 * d
        stopping.check()   # a tile row is well under a second: a signal is never kept waiting long
    return float(total)


def energy_distance(manifold, x: torch.Tensor, y: torch.Tensor, chunk: int = 2048) -> float:
    """V-statistic energy distance 2 E|X-Y| - E|X-X'| - E|Y-Y'| on the embedded points.

    |.| is the Euclidean (chordal) distance between ``manifold.embed`` of the points,
    which makes this a metric between distributions. A manifold class with a closed form
    in :data:`FAST_PAIR_SUMS` (e.g. the circle's O(n log n) one) replaces the O(n^2) tiled sums.
    """
    n, m = x.shape[0], y.shape[0]
    if n == 0 or m == 0:
        raise ValueError(f"energy_distance needs non-empty samples, got {n} and {m} points")
    with torch.no_grad():
        fast = fast_pair_sum(manifold)
        if fast is not None:
            sxy, sxx, syy = fast(manifold, x, y), fast(manifold, x, x), fast(manifold, y, y)
        else:
            ex = manifold.embed(x.double()).reshape(n, -1)
            ey = manifold.embed(y.double()).reshape(m, -1)
            sxy = _pair_sum(ex, ey, chunk)
            sxx = _pair_sum(ex, ex, chunk, same=True)
            syy = _pair_sum(ey, ey, chunk, same=True)
    value = 2.0 * sxy / (n * m) - sxx / (n * n) - syy / (m * m)
    return max(value, 0.0)  # it is >= 0 exactly; only round-off goes below


def _per_run(fn: Callable[..., torch.Tensor], *tensors: torch.Tensor,
             runs_per_chunk: int | None = None) -> torch.Tensor:
    """fn on float64 slices of stacked runs (K, n, D), a few runs at a time (default: as many as keep
    each distance matrix under 2^24 entries), concatenated: (K,)."""
    if runs_per_chunk is None:
        runs_per_chunk = max(1, (1 << 24) // (max(t.shape[1] for t in tensors) ** 2))
    out = []
    for i in range(0, tensors[0].shape[0], runs_per_chunk):
        out.append(fn(*(t[i:i + runs_per_chunk].double() for t in tensors)))
        stopping.check()
    return torch.cat(out)


def _mean_distance(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return torch.cdist(a, b).mean((-1, -2))


def energy_distances(x: torch.Tensor, y: torch.Tensor, runs_per_chunk: int | None = None) -> torch.Tensor:
    """V-statistic energy distances between feature vectors x (K, n, D) and y (K, m, D), run by run: (K,).

    For stacked runs (a filter's), on features already in R^D; float64, a few runs at a time.
    """
    def ed(a, b):
        return (2.0 * _mean_distance(a, b) - _mean_distance(a, a) - _mean_distance(b, b)).clamp_min(0.0)

    return _per_run(ed, x, y, runs_per_chunk=runs_per_chunk)


def energy_distance_gaps(a: torch.Tensor, b: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """energy_distances(a, target) - energy_distances(b, target) per run, (K,), for features (K, n, D).

    The target's own pair term cancels from the difference, so it is never computed: four of the
    two distances' six pairwise means.
    """
    def gap(x, y, t):
        return (2.0 * _mean_distance(x, t) - _mean_distance(x, x)
                - 2.0 * _mean_distance(y, t) + _mean_distance(y, y))

    return _per_run(gap, a, b, target)


def noise_floor(manifold, sample: Callable[[int], torch.Tensor], n: int, repeats: int = 5) -> float:
    """Expected energy distance between two independent size-n draws of ``sample``.

    For i.i.d. draws that expectation is exactly 2 E|X-X'| / n (the V-statistic's
    diagonal), the level a perfect transport map reaches. E|X-X'| is estimated by the
    unbiased pair mean over ``repeats`` draws of size n: a single realised distance
    scatters by about +-70% around its mean, this estimate by about 1%.
    """
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    if n < 2:
        raise ValueError(f"noise_floor needs n >= 2, got {n}")
    mean_pair = 0.0
    fast = fast_pair_sum(manifold)
    with torch.no_grad():
        for _ in range(repeats):
            x = sample(n)
            if fast is not None:
                total = fast(manifold, x, x)
            else:
                e = manifold.embed(x).reshape(n, -1).double()
                total = _pair_sum(e, e, 2048, same=True)
            mean_pair += total / (n * (n - 1)) / repeats  # the diagonal pairs are zero
    return 2.0 * mean_pair / n


def transport_cost(manifold, x: torch.Tensor, y: torch.Tensor) -> float:
    """Mean cost 0.5 d(x_i, y_i)^2 of the paired points (x_i mapped to y_i)."""
    with torch.no_grad():
        return float(0.5 * manifold.sq_dist(x.double(), y.double()).mean())


def rms_geodesic_error(manifold, a: torch.Tensor, b: torch.Tensor) -> float:
    """Root-mean-square geodesic distance between paired points."""
    with torch.no_grad():
        return float(manifold.sq_dist(a.double(), b.double()).clamp_min(0.0).mean().sqrt())


def kde_log_density(manifold, centres: torch.Tensor, x: torch.Tensor, chunk: int = 2048) -> torch.Tensor:
    """log of a geodesic Gaussian KDE of ``centres`` at points x, up to the normalising constant: (n,).

    Kernel exp(-d^2 / 2h^2), h by Scott's rule in the tangent dimension k, h = s n^(-1/(k+4)), with
    s^2 = E d(X, X')^2 / 2k (the per-coordinate variance of a Gaussian).
    """
    k, n = manifold.tangent_dim, centres.shape[0]
    with torch.no_grad():
        c = centres.double()
        spread = manifold.pairwise_sq_dist(c[:chunk], c[:chunk]).mean() / (2 * k)
        h2 = float(spread) * n ** (-2.0 / (k + 4))
        out = [torch.logsumexp(-0.5 * manifold.pairwise_sq_dist(x[i:i + chunk].double(), c) / h2, -1)
               for i in range(0, x.shape[0], chunk)]
    return torch.cat(out) - math.log(n)


def low_density_shares(manifold, target: torch.Tensor, held_out: torch.Tensor, pushed: torch.Tensor,
                       level: float = 0.01) -> tuple[float, float]:
    """(share of ``pushed``, share of ``held_out``) where a KDE of ``target`` is below ``level`` x its maximum.

    The split diagnostic: a forward map that cannot jump leaves a band of the source where the target
    has almost no mass; the held-out target samples give the share a perfect map would have. The
    maximum is taken over the held-out points.
    """
    ref = kde_log_density(manifold, target, held_out)
    cut = float(ref.max()) + math.log(level)
    return (float((kde_log_density(manifold, target, pushed) < cut).double().mean()),
            float((ref < cut).double().mean()))


def mode_masses(manifold, x: torch.Tensor, modes: torch.Tensor, radius: float,
                 weights: torch.Tensor | None = None) -> list[float]:
    """Mass of the points nearest to each mode and within ``radius`` of it (geodesic distance)."""
    x = x.double()
    d = torch.stack([manifold.dist(x, modes[k].double().expand_as(x)) for k in range(modes.shape[0])], -1)
    near, k = d.min(-1)
    w = torch.full((x.shape[0],), 1.0 / x.shape[0], dtype=torch.float64) if weights is None else weights.double()
    return [float((w * ((k == j) & (near < radius))).sum()) for j in range(modes.shape[0])]


def bootstrap_ci(values, level: float = 0.95, reps: int = 4000, seed: int = 0) -> tuple[float, float]:
    """The percentile bootstrap interval of the mean of ``values`` (S,): the S values resampled ``reps``
    times (seeded, so the same values give the same interval). For a difference between two filters on
    the same runs, pass the per-run differences (a paired interval)."""
    v = torch.as_tensor(values, dtype=torch.float64).reshape(-1)
    v = v[torch.isfinite(v)]
    if v.numel() == 0:
        return float("nan"), float("nan")
    if v.numel() == 1:
        return float(v[0]), float(v[0])
    g = torch.Generator().manual_seed(seed)
    means = v[torch.randint(v.numel(), (reps, v.numel()), generator=g)].mean(1)
    q = torch.tensor([(1 - level) / 2, (1 + level) / 2], dtype=torch.float64)
    lo, hi = torch.quantile(means, q)
    return float(lo), float(hi)


def circular_hpd_levels(draws: torch.Tensor, truth: torch.Tensor, kappa: float | None = None) -> torch.Tensor:
    """For each run and angle, the posterior mass whose density exceeds the density at the truth: the
    truth lies in the alpha highest-density set exactly when this is <= alpha (so, for a calibrated
    filter, it is uniform on [0, 1]). draws (K, M, d) angles, truth (K, d); von Mises KDE per angle,
    bandwidth by the rule of thumb of each angle's circular spread (``kappa`` fixes it). (K, d)."""
    a = draws.double()
    t = truth.double().reshape(a.shape[0], 1, -1)
    m = a.shape[1]
    if kappa is None:
        r = torch.sqrt(torch.cos(a).mean(1) ** 2 + torch.sin(a).mean(1) ** 2).clamp(1e-6, 1 - 1e-6)   # (K, d)
        sigma = torch.sqrt(-2.0 * torch.log(r))
        h = 1.06 * sigma * m ** (-0.2)
        k = (1.0 / h.square()).clamp(1.0, 1e4).unsqueeze(1)                                          # (K, 1, d)
    else:
        k = torch.full_like(t, float(kappa))
    # densities up to a common factor: mean_j exp(k (cos(x - a_j) - 1))
    dens_draws = torch.exp(k.unsqueeze(1) * (torch.cos(a.unsqueeze(2) - a.unsqueeze(1)) - 1)).mean(2)   # (K, M, d)
    dens_truth = torch.exp(k * (torch.cos(t - a) - 1)).mean(1)                                             # (K, d)
    return (dens_draws > dens_truth.unsqueeze(1)).double().mean(1)


def dawid_sebastiani_scores(manifold: Manifold, cloud: torch.Tensor, truth: torch.Tensor) -> torch.Tensor:
    """The Dawid-Sebastiani score log det S + (v - mu)^T S^-1 (v - mu) of each truth under the Gaussian fit
    (mu, S) of its cloud, in the manifold's chart at the cloud's mean: cloud (B, n, *point), truth (B, *point)
    -> (B,), float64. Lower is better; a proper score of the first two moments, so a cloud too narrow for its
    errors loses to a wider one, and a wide one to a narrower one that is as accurate."""
    base = manifold.mean(cloud)
    v = manifold.chart_log(base.unsqueeze(1).expand_as(cloud), cloud).double()
    t = manifold.chart_log(base, truth).double()
    mu = v.mean(1)
    dv = v - mu[:, None]
    cov = dv.transpose(1, 2) @ dv / max(v.shape[1] - 1, 1)
    eye = torch.eye(v.shape[-1], dtype=torch.float64, device=v.device)
    cov = cov + 1e-9 * cov.diagonal(dim1=-2, dim2=-1).mean(-1).clamp_min(1e-30)[:, None, None] * eye
    chol = torch.linalg.cholesky(cov)
    z = torch.linalg.solve_triangular(chol, (t - mu).unsqueeze(-1), upper=False).squeeze(-1)
    return 2.0 * chol.diagonal(dim1=-2, dim2=-1).log().sum(-1) + z.square().sum(-1)
