"""Transport problems whose optimal map T* is known exactly, and the scores of a map against it.

Two families, for the cost c = d^2 / 2 with the geodesic distance d:

* :class:`CircleQuantileProblem`: any pair of densities on S1 (mixtures of wrapped Gaussians and the
  uniform density). The optimal map is the shifted monotone rearrangement
  T*(x) = G^-1(F(x) - alpha*) mod 2pi, with F, G the CDFs of P and Q from 0 and G^-1 lifted to R by
  G^-1(u + 1) = G^-1(u) + 2pi (Delon, Salomon & Sobolevski 2010). F is closed-form (sums of normal
  CDFs over the wraps); G^-1 is inverted on a fine grid, and alpha* minimises
  int_0^1 (F^-1(u) - G^-1(u - alpha))^2 du, found from its first-order condition on a fine grid:
  from the densities, no sample solve.
* :class:`PotentialProblem`: any manifold. T*(x) = exp_x(-grad phi*(x)) for a smooth potential
  phi* = scale * sum_k a_k cos(<w_k, embed(x)> + b_k) (random features of the manifold's embedding),
  and Q = T*#P. On flat manifolds (R^n, T^d, SE(2) with its product metric) phi* is c-concave iff
  its Hessian is <= I everywhere (Brenier; Cordero-Erausquin 1999 on the torus), which
  :meth:`PotentialProblem.hessian_bound` guarantees from the coefficients. On SO(3) a C^2-small
  potential is c-concave (McCann 2001); :func:`cyclical_monotonicity` checks every problem on samples.

Scores (:func:`score_map`) follow Korotin et al. (NeurIPS 2021):
L2-UVP = 100 * E_P d(T(x), T*(x))^2 / Var(Q), with Var(Q) = (1/2) E d(Y, Y')^2 for independent
Y, Y' ~ Q (on R^n this is the trace of the covariance, E|Y - EY|^2; it needs no mean on a manifold).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import torch
from scipy.special import ndtr

from otm.manifolds import SE2, Circle, Euclidean, Manifold, Torus
from otm.registry import Registry

TWO_PI = 2.0 * math.pi
#: wraps of each Gaussian summed into a wrapped density or CDF (|k| <= 4: exact to float64 for scale <= 2)

MapFn = Callable[[torch.Tensor], torch.Tensor]


class KnownMapProblem:
    """P, Q and the optimal map T* of one problem; subclasses define the sampling and T*."""

    name: str = "problem"
    manifold: Manifold

    def sample_source(self, n: int, generator: torch.Generator) -> torch.Tensor:
        raise NotImplementedError

    def sample_target(self, n: int, generator: torch.Generator) -> torch.Tensor:
        raise NotImplementedError

    def optimal_map(self, x: torch.Tensor) -> torch.Tensor:
        """T*(x) for source points x."""
        raise NotImplementedError

    def sample_pairs(self, n: int, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        """(x, T*(x)) for n fresh x ~ P: then T*(x) ~ Q, and x = T*^-1(T*(x)) scores a backward map."""
        x = self.sample_source(n, generator)
        return x, self.optimal_map(x)

    def target_variance(self, n: int = 1 << 21, seed: int = 12345) -> float:
        """Var(Q) = (1/2) E d(Y, Y')^2, by Monte Carlo on n independent pairs (relative error ~1e-3)."""
        return self._cached(("target", n, seed), lambda: _half_mean_sq_dist(
            self.manifold, lambda k, g: self.sample_target(k, g), n, seed))

    def source_variance(self, n: int = 1 << 21, seed: int = 12346) -> float:
        """Var(P), as :meth:`target_variance` (the denominator of a backward map's UVP)."""
        return self._cached(("source", n, seed), lambda: _half_mean_sq_dist(
            self.manifold, lambda k, g: self.sample_source(k, g), n, seed))

    def _cached(self, key, compute) -> float:
        """A Monte-Carlo constant of the problem, computed once per problem and arguments."""
        cache = self.__dict__.setdefault("_constants", {})
        if key not in cache:
            cache[key] = compute()
        return cache[key]

    def exact_cost(self, n: int = 1 << 21, seed: int = 12347) -> float:
        """E_P c(x, T*(x)), by Monte Carlo on n source points."""
        def compute():
            g = torch.Generator().manual_seed(seed)
            total, done = 0.0, 0
            for k in _chunks(n):
                x, y = self.sample_pairs(k, g)
                total += float(0.5 * self.manifold.sq_dist(x.double(), y.double()).sum())
                done += k
            return total / done
        return self._cached(("cost", n, seed), compute)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name})"


def _chunks(n: int, size: int = 1 << 18):
    for i in range(0, n, size):
        yield min(size, n - i)


def _half_mean_sq_dist(manifold: Manifold, sample, n: int, seed: int) -> float:
    g = torch.Generator().manual_seed(seed)
    total = 0.0
    for k in _chunks(n):
        a, b = sample(k, g).double(), sample(k, g).double()
        total += float(manifold.sq_dist(a, b).sum())
    return 0.5 * total / n


# ---- S1: densities and quantile maps ------------------------------------------------------


@dataclass(frozen=True)
class WrappedMixture:
    """A density on S1: weights w_k of wrapped normals N(mean_k, scale_k^2) plus ``uniform`` of the uniform one."""

    means: tuple[float, ...]
    scales: tuple[float, ...]
    weights: tuple[float, ...] = ()
    uniform: float = 0.0

    def __post_init__(self):
        weights = self.weights or tuple((1.0 - self.uniform) / len(self.means) for _ in self.means)
        object.__setattr__(self, "weights", tuple(float(w) for w in weights))
        if not (len(self.means) == len(self.scales) == len(self.weights)):
            raise ValueError("means, scales and weights need one entry per component")
        if any(s <= 0 or s > 2.0 for s in self.scales):
            raise ValueError(f"scales {self.scales}: must lie in (0, 2] (the wraps summed are |k| <= 4)")
        if abs(sum(self.weights) + self.uniform - 1.0) > 1e-9 or min(self.weights, default=0) < 0:
            raise ValueError("weights and uniform must be >= 0 and sum to 1")

    def _wraps(self) -> np.ndarray:
        """The wraps k of t + 2 pi k (t in [0, 2pi], means in [0, 2pi)) that come within 9 scales of a
        mean: the others add under 1e-18 to the density and to the CDF's increments."""
        k = 1 + math.ceil(9.0 * max(self.scales, default=0.0) / TWO_PI)
        return np.arange(-k, k + 1)

    def _components(self) -> tuple[np.ndarray, np.ndarray]:
        return np.remainder(np.array(self.means), TWO_PI)[:, None], np.array(self.scales)[:, None]

    def density(self, theta: np.ndarray) -> np.ndarray:
        t = np.asarray(theta, dtype=np.float64)[..., None, None]
        mu, s = self._components()
        z = (t + TWO_PI * self._wraps() - mu) / s
        pdf = np.exp(-0.5 * z * z) / (s * math.sqrt(TWO_PI))
        return (np.array(self.weights) * pdf.sum(-1)).sum(-1) + self.uniform / TWO_PI

    def cdf(self, theta: np.ndarray) -> np.ndarray:
        """Mass of [0, theta) for theta in [0, 2pi], closed-form."""
        t = np.asarray(theta, dtype=np.float64)[..., None, None]
        mu, s = self._components()
        wraps = self._wraps()
        per = ndtr((t + TWO_PI * wraps - mu) / s) - ndtr((TWO_PI * wraps - mu) / s)
        return (np.array(self.weights) * per.sum(-1)).sum(-1) + self.uniform * t[..., 0, 0] / TWO_PI

    def sample(self, n: int, generator: torch.Generator) -> torch.Tensor:
        probs = torch.tensor([*self.weights, self.uniform], dtype=torch.float64)
        comp = torch.multinomial(probs, n, replacement=True, generator=generator)
        means = torch.tensor([*self.means, 0.0], dtype=torch.float64)[comp]
        scales = torch.tensor([*self.scales, 0.0], dtype=torch.float64)[comp]
        normal = means + scales * torch.randn(n, generator=generator, dtype=torch.float64)
        uniform = TWO_PI * torch.rand(n, generator=generator, dtype=torch.float64)
        out = torch.where(comp == len(self.means), uniform, normal)
        return torch.remainder(out, TWO_PI).to(torch.get_default_dtype())


class _Quantile:
    """F^-1 of a :class:`WrappedMixture` on [0, 1], lifted to R by F^-1(u + 1) = F^-1(u) + 2pi."""

    def __init__(self, dist: WrappedMixture, grid: int):
        theta = np.linspace(0.0, TWO_PI, grid + 1)
        cdf = dist.cdf(theta)
        cdf[0], cdf[-1] = 0.0, 1.0
        # where the density underflows the CDF is flat; a 1e-15 ramp per cell keeps it strictly increasing
        # for np.interp (1e-9 of mass in all), and the quantile crosses the gap in one step
        self.theta, self.cdf = theta, np.maximum.accumulate(cdf) + 1e-15 * np.arange(grid + 1)
        self.cdf /= self.cdf[-1]

    def __call__(self, u: np.ndarray) -> np.ndarray:
        k = np.floor(u)
        return np.interp(u - k, self.cdf, self.theta) + TWO_PI * k


class CircleQuantileProblem(KnownMapProblem):
    """S1 with P, Q :class:`WrappedMixture` densities; T* the optimally shifted monotone rearrangement.

    alpha* is the root of the first-order condition int_0^2pi (T_alpha(x) - x) dx = 0 (the derivative
    of the convex int_0^1 (F^-1(u) - G^-1(u - alpha))^2 du, substituted x = F^-1(u)), with the integral
    a midpoint sum over ``grid`` points: its integrand jumps only where T does, so the root is exact to
    ~1/grid in mass. G^-1 is interpolated on ``grid`` + 1 points; F is closed-form.
    """

    def __init__(self, name: str, source: WrappedMixture, target: WrappedMixture, grid: int = 1 << 20):
        from scipy.optimize import brentq  # imported where it is used: scipy.optimize costs 0.4 s of start-up

        self.name, self.manifold = name, Circle()
        self.source, self.target = source, target
        self._g_inv = _Quantile(target, grid)
        x = (np.arange(grid) + 0.5) * (TWO_PI / grid)
        fx = np.concatenate([source.cdf(c) for c in np.array_split(x, max(1, grid >> 16))])

        def imbalance(alpha: float) -> float:
            return float(np.mean(self._g_inv(fx - alpha) - x))

        # decreasing in alpha, positive at -1 (every point moved a turn forward) and negative at +1
        self.shift = float(brentq(imbalance, -1.0, 1.0, xtol=1e-14))
        move = self._g_inv(fx - self.shift) - x
        px = np.concatenate([source.density(c) for c in np.array_split(x, max(1, grid >> 16))])
        #: the largest displacement on P's support (density above 1e-12 of its top): at most pi if optimal
        self.max_displacement = float(np.abs(move[px > 1e-12 * px.max()]).max())
        self._cost = 0.5 * float(np.sum(px * move ** 2)) * (TWO_PI / grid)

    def sample_source(self, n, generator):
        return self.source.sample(n, generator)

    def sample_target(self, n, generator):
        return self.target.sample(n, generator)

    def optimal_map(self, x):
        u = self.source.cdf(np.remainder(x.detach().cpu().double().numpy(), TWO_PI))
        y = np.remainder(self._g_inv(u - self.shift), TWO_PI)
        return torch.as_tensor(y, dtype=x.dtype, device=x.device)

    def exact_cost(self, n: int = 0, seed: int = 0) -> float:
        """(1/2) int p(x) d(x, T*(x))^2 dx on the grid (``n``, ``seed`` unused: no sampling)."""
        return self._cost

    def target_variance(self, n: int = 0, seed: int = 0) -> float:
        """Var(Q) by quadrature (``n``, ``seed`` unused: no sampling)."""
        return self._cached(("target",), lambda: _circle_half_mean_sq_dist(self.target))

    def source_variance(self, n: int = 0, seed: int = 0) -> float:
        """Var(P) by quadrature (``n``, ``seed`` unused: no sampling)."""
        return self._cached(("source",), lambda: _circle_half_mean_sq_dist(self.source))


def _circle_half_mean_sq_dist(dist: WrappedMixture, grid: int = 1 << 18) -> float:
    """(1/2) E d(Y, Y')^2 for independent Y, Y' ~ ``dist``: the circular autocorrelation of its cell masses
    (by FFT) against the squared distance of each lag; cell-centre quadrature, exact to ~(2pi / grid)^2."""
    mass = np.diff(dist.cdf(np.linspace(0.0, TWO_PI, grid + 1)))
    spectrum = np.fft.rfft(mass)
    lag_mass = np.fft.irfft(spectrum * spectrum.conj(), n=grid)   # sum_i mass_i mass_(i + k)
    lag = np.arange(grid) * (TWO_PI / grid)
    return 0.5 * float(np.dot(lag_mass, np.minimum(lag, TWO_PI - lag) ** 2))


# ---- every manifold: gradients of smooth potentials ------------------------------------


def angle_pairs(manifold: Manifold) -> list[tuple[int, int]] | None:
    """The (cos, sin) embedding components of each angle of a flat manifold (R^n: none), or None where
    the manifold is not flat (SO(3)) or its embedding is not of that form."""
    if isinstance(manifold, Torus):
        return [(j, j + manifold.dim) for j in range(manifold.dim)]
    if isinstance(manifold, SE2):
        return [(2, 3)]
    if isinstance(manifold, Euclidean):
        return []
    if isinstance(manifold, Circle):
        return [(0, 1)]
    return None


@dataclass
class RandomFeaturePotential:
    """phi(x) = <c, embed(x)> + scale * sum_k a_k cos(<w_k, embed(x)> + b_k), drawn from ``seed``.

    The linear part c (|c| = ``linear``) moves P as a whole (a translation on R^n and SE(2)'s
    position, a rotation-like drift on SO(3), on the torus a pull of each angle towards a point);
    the random features (w_k ~ N(0, frequency^2 I / embed_dim), so |w_k| ~ frequency in any
    dimension, b_k ~ U[0, 2pi), a_k ~ N(0, 1) / sqrt(features)) bend it, coupling the coordinates.
    """

    manifold: Manifold
    scale: float
    features: int = 8
    frequency: float = 1.0
    seed: int = 0
    linear: float = 0.0
    c: torch.Tensor = field(init=False)
    w: torch.Tensor = field(init=False)
    b: torch.Tensor = field(init=False)
    a: torch.Tensor = field(init=False)

    def __post_init__(self):
        g = torch.Generator().manual_seed(self.seed)
        e = self.manifold.embed_dim
        self.w = self.frequency / math.sqrt(e) * torch.randn(self.features, e, generator=g, dtype=torch.float64)
        self.b = TWO_PI * torch.rand(self.features, generator=g, dtype=torch.float64)
        self.a = torch.randn(self.features, generator=g, dtype=torch.float64) / math.sqrt(self.features)
        c = torch.randn(e, generator=g, dtype=torch.float64)
        self.c = self.linear * c / c.norm()

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        e = self.manifold.embed(x.double())
        return e @ self.c + self.scale * (self.a * torch.cos(e @ self.w.T + self.b)).sum(-1)

    def gradient(self, x: torch.Tensor) -> torch.Tensor:
        """The Riemannian gradient in tangent coordinates (autograd, float64)."""
        return self.manifold.riemannian_grad(self, x.double())

    def hessian_bound(self) -> float | None:
        """An upper bound on |Hess phi| over the whole of a flat manifold (R^n, T^d, SE(2), S1); None elsewhere.

        Their embeddings (coordinates; cos and sin of each angle) have isometric first derivatives,
        and the second derivative of an angle's pair (cos, sin) is (-cos, -sin) along that angle
        alone. So Hess <u, e> is diagonal with entries bounded by the norms of u's angle pairs, and
        |Hess cos(<w, e> + b)| <= |w|^2 + max_pair |w_pair|. A bound < 1 makes phi c-concave
        (Hess phi < I everywhere: Brenier on R^n, Cordero-Erausquin 1999 on the torus).
        """
        pairs = angle_pairs(self.manifold)
        if pairs is None:
            return None

        def pair_max(u: torch.Tensor) -> torch.Tensor:
            if not pairs:
                return torch.zeros(u.shape[:-1], dtype=u.dtype)
            return torch.stack([u[..., [i, j]].norm(dim=-1) for i, j in pairs], -1).amax(-1)

        per = self.w.square().sum(-1) + pair_max(self.w)
        return float(pair_max(self.c)) + self.scale * float((self.a.abs() * per).sum())


class PotentialProblem(KnownMapProblem):
    """T*(x) = exp_x(-grad phi*(x)) for a smooth c-concave phi*, P any sampler, Q = T*#P."""

    def __init__(self, name: str, manifold: Manifold, source: Callable[[int, torch.Generator], torch.Tensor],
                 potential: RandomFeaturePotential):
        self.name, self.manifold, self._source, self.potential = name, manifold, source, potential

    def sample_source(self, n, generator):
        return self._source(n, generator)

    def sample_target(self, n, generator):
        return self.optimal_map(self.sample_source(n, generator))

    def optimal_map(self, x):
        out = torch.cat([self.manifold.exp(xb.double(), -self.potential.gradient(xb))
                         for xb in torch.split(x, 1 << 17)])
        return self.manifold.wrap(out).to(x.dtype)


def riemannian_hessian_max(manifold: Manifold, f: Callable[[torch.Tensor], torch.Tensor],
                           x: torch.Tensor) -> torch.Tensor:
    """The largest eigenvalue of the Riemannian Hessian of f at each point x, relative to the metric.

    v -> f(exp_x(v)) twice differentiated at v = 0 (exp is the Riemannian exponential, so these are
    normal coordinates and the second derivative is the Hessian), scaled by the inverse metric.
    """
    k = manifold.tangent_dim
    x = x.double()
    v = torch.zeros(x.shape[0], k, dtype=torch.float64, requires_grad=True)
    with torch.enable_grad():
        (g,) = torch.autograd.grad(f(manifold.exp(x, v)).sum(), v, create_graph=True)
        rows = [torch.autograd.grad(g[:, i].sum(), v, retain_graph=i < k - 1)[0] for i in range(k)]
    hess = torch.stack(rows, -2)
    s = manifold.metric_diag().double().rsqrt()
    return torch.linalg.eigvalsh(s[:, None] * hess * s[None, :]).amax(-1).detach()


# ---- the check of optimality on samples -------------------------------------------------


@dataclass
class MonotonicityCheck:
    """c-cyclical monotonicity of a map on samples: sum c(x_i, T x_i) <= sum c(x_i, T x_sigma(i)).

    ``violations``: the share of tested cycles whose gain from re-pairing exceeds ``tolerance``;
    ``worst``: the largest gain, relative to the cycle's own cost (0 when none gains).
    """

    cycles: int
    violations: float
    worst: float
    tolerance: float

    @property
    def passed(self) -> bool:
        return self.violations == 0.0


def cyclical_monotonicity(manifold: Manifold, tmap: MapFn, x: torch.Tensor, generator: torch.Generator,
                          cycles: int = 20_000, lengths: tuple[int, ...] = (2, 3, 5),
                          local_scales: tuple[float, ...] = (0.01, 0.1, 0.3),
                          tolerance: float = 1e-9) -> MonotonicityCheck:
    """Test c-cyclical monotonicity of ``tmap`` on random cycles of the points x (float64).

    Two kinds of cycles: random sets of ``lengths`` points of x, each re-paired by the cyclic shift
    (any permutation is a product of cycles, so cycles suffice), and pairs (x, exp_x(r v)) of a point
    and a random neighbour at each distance r of ``local_scales``, which catch a map that is not
    monotone at small scales (a Hessian of phi past the c-concave bound). A violation is a cycle whose
    re-pairing lowers its cost by more than ``tolerance`` (relative to the cycle's cost, plus 1e-12).
    """
    x = x.double()
    tx = tmap(x).double()
    gains, own_costs = [], []
    n = x.shape[0]
    for length in lengths:
        idx = torch.randint(n, (cycles, length), generator=generator)
        xs, ts = x[idx], tx[idx]
        own = 0.5 * manifold.sq_dist(xs, ts).sum(-1)
        shifted = 0.5 * manifold.sq_dist(xs, ts.roll(-1, dims=1)).sum(-1)
        gains.append(own - shifted)
        own_costs.append(own)
    k = manifold.tangent_dim
    for r in local_scales:
        base = x[torch.randint(n, (cycles,), generator=generator)]
        v = torch.randn(cycles, k, generator=generator, dtype=torch.float64)
        v = v / manifold.sq_norm(v).sqrt()[:, None]
        near = manifold.exp(base, r * v)
        tb, tn = tmap(base).double(), tmap(near).double()
        own = 0.5 * (manifold.sq_dist(base, tb) + manifold.sq_dist(near, tn))
        swapped = 0.5 * (manifold.sq_dist(base, tn) + manifold.sq_dist(near, tb))
        gains.append(own - swapped)
        own_costs.append(own)
    gain, own = torch.cat(gains), torch.cat(own_costs)
    rel = gain / (own + 1e-12)
    bad = rel > tolerance
    return MonotonicityCheck(cycles=int(gain.numel()), violations=float(bad.double().mean()),
                             worst=float(rel.clamp_min(0).max()), tolerance=tolerance)


# ---- scores -------------------------------------------------------------------------------


@dataclass
class MapScore:
    """A map's errors against T* on fresh points: L2-UVP (%), the 95th percentile of d(T(x), T*(x)),
    and its transport cost over the exact one."""

    uvp: float
    p95: float
    cost_ratio: float

    def as_dict(self) -> dict[str, float]:
        return {"uvp": self.uvp, "p95": self.p95, "cost_ratio": self.cost_ratio}


def score_map(manifold: Manifold, x: torch.Tensor, mapped: torch.Tensor, reference: torch.Tensor,
              variance: float, exact_cost: float) -> MapScore:
    """Scores of the images ``mapped`` = T(x) against ``reference`` = T*(x) (Var and cost of the side mapped to)."""
    err = manifold.sq_dist(mapped.double(), reference.double())
    cost = 0.5 * manifold.sq_dist(x.double(), mapped.double()).mean()
    return MapScore(uvp=100.0 * float(err.mean()) / variance,
                    p95=float(torch.quantile(err.clamp_min(0).sqrt().float(), 0.95)),
                    cost_ratio=float(cost) / exact_cost)


# ---- the population problem of a run's own P and Q ------------------------------------------

#: manifold class -> ``fn(manifold, source, target)``: the :class:`KnownMapProblem` of two of otm's
#: distributions (otm.distributions) whose optimal map is known, or None (``@KNOWN_PROBLEMS.register(cls)``)
KNOWN_PROBLEMS: Registry[Callable] = Registry("known optimal map")


def known_problem(manifold: Manifold, source, target) -> KnownMapProblem | None:
    """The problem of P = ``source`` and Q = ``target`` with its exact T*, where one is registered for the
    manifold and the pair is of a kind it solves; else None (then no UVP can be scored)."""
    build = KNOWN_PROBLEMS.lookup(manifold)
    return None if build is None else build(manifold, source, target)


def wrapped_mixture(dist) -> WrappedMixture | None:
    """A circle distribution of otm.distributions (Gaussian, uniform, mixtures of them) as a
    :class:`WrappedMixture`, or None."""
    from otm.distributions.components import Gaussian, Mixture, Uniform

    if isinstance(dist, Uniform):
        return WrappedMixture((), (), (), 1.0)
    if isinstance(dist, Gaussian):
        scale = float(dist.scale.reshape(-1)[0])
        return WrappedMixture((float(dist.mean.reshape(-1)[0]),), (scale,)) if 0 < scale <= 2.0 else None
    if isinstance(dist, Mixture):
        parts = [wrapped_mixture(c) for c in dist.components]
        if any(p is None for p in parts):
            return None
        w = (dist.weights / dist.weights.sum()).tolist()
        means, scales, weights = [], [], []
        for part, wk in zip(parts, w):
            means += part.means
            scales += part.scales
            weights += [wk * x for x in part.weights]
        uniform = sum(wk * part.uniform for part, wk in zip(parts, w))
        return WrappedMixture(tuple(means), tuple(scales), tuple(weights), uniform)
    return None


@KNOWN_PROBLEMS.register(Circle)
def _circle_problem(manifold: Circle, source, target) -> CircleQuantileProblem | None:
    p, q = wrapped_mixture(source), wrapped_mixture(target)
    # a run's scores: 2^18 grid points put T*'s shift and quantiles within ~1e-5 in mass, orders of
    # magnitude below a trained map's error, in a quarter of the benchmark cases' time
    return None if p is None or q is None else CircleQuantileProblem("run", p, q, grid=1 << 18)


def uvp_scores(problem: KnownMapProblem, forward: MapFn, backward: MapFn | None, n: int,
               generator: torch.Generator) -> dict[str, float]:
    """L2-UVP (%) of a forward and (unless None) a backward map against T* on n fresh pairs (x, T*(x)),
    and the 95th percentile of their pointwise errors: the keys metrics.json reports."""
    m = problem.manifold
    x, tx = problem.sample_pairs(n, generator)
    fwd = score_map(m, x, forward(x), tx, problem.target_variance(), problem.exact_cost())
    out = {"uvp_forward": fwd.uvp, "p95_forward": fwd.p95}
    if backward is not None:
        back = score_map(m, tx, backward(tx), x, problem.source_variance(), problem.exact_cost())
        out.update(uvp_backward=back.uvp, p95_backward=back.p95)
    return out


# ---- the benchmark's cases ----------------------------------------------------------------

#: a case's kind: smooth maps, and S1 maps that jump at a split point or contract across the cut locus
KINDS = ("smooth", "jump", "contract")


@dataclass(frozen=True)
class Case:
    """A named problem of the benchmark: ``build()`` makes it (S1 grids take a few seconds)."""

    name: str
    kind: str
    build: Callable[[], KnownMapProblem]
    description: str
    listed: bool = True


def _circle(name, kind, source, target, description, listed=True):
    return Case(name, kind, lambda: CircleQuantileProblem(name, source, target), description, listed)


def _potential(name, manifold, source, source_text, scale, linear, seed, listed=True):
    text = (f"P {source_text}; phi = <c, embed(x)> + {scale} sum of 8 random cosine features, |c| = {linear}, "
            f"seed {seed}")
    return Case(name, "smooth",
                lambda: PotentialProblem(name, manifold, source,
                                         RandomFeaturePotential(manifold, scale=scale, linear=linear, seed=seed)),
                text, listed)


def _gaussian(manifold, mean, scale):
    from otm.distributions import Gaussian

    return Gaussian(manifold, mean, scale).sample


def _haar(manifold):
    return lambda n, g: manifold.random_uniform(n, g)


def benchmark_cases() -> dict[str, Case]:
    """The cases of scripts/map_benchmark.py: ``listed`` ones (developed on) and unlisted checks of the
    same kinds (other densities, potentials and seeds), by name."""
    from otm.manifolds import SO3

    W = WrappedMixture
    so3, se2 = SO3(), SE2()
    t2, t4, t8, r4, r8 = Torus(2), Torus(4), Torus(8), Euclidean(4), Euclidean(8)
    cases = [
        # S1: smooth maps (slope within [0.01, 5] on P's bulk), splits, contractions across the cut locus
        _circle("s1_smooth", "smooth", W((0.0,), (0.8,), uniform=0.3), W((2.0,), (0.7,), uniform=0.5),
                "0.3 U + 0.7 N(0, 0.8^2) -> 0.5 U + 0.5 N(2, 0.7^2)"),
        _circle("s1_jump", "jump", W((0.0,), (0.3,)), W((2.7,), (0.6,)),
                "N(0, 0.3^2) -> N(2.7, 0.6^2) (distribution=s1_far): jumps by 2.5 rad in P's bulk"),
        _circle("s1_contract", "contract", W((math.pi,), (1.0,)), W((0.0,), (0.08,)),
                "N(pi, 1) -> N(0, 0.08^2): the circle onto a narrow target, split at Q's cut locus pi"),
        _circle("s1_smooth_b", "smooth", W((0.5, 3.0), (0.4, 0.6), (0.5, 0.5)), W((1.5,), (0.6,), uniform=0.4),
                "N(0.5, 0.4^2) / 2 + N(3, 0.6^2) / 2 -> 0.4 U + 0.6 N(1.5, 0.6^2)", listed=False),
        _circle("s1_jump_b", "jump", W((0.0,), (0.5,)), W((3.0,), (0.3,)),
                "N(0, 0.5^2) -> N(3, 0.3^2): jumps by 2.6 rad in P's bulk", listed=False),
        _circle("s1_contract_b", "contract", W((), (), (), 1.0), W((0.5,), (0.1,)),
                "U -> N(0.5, 0.1^2): the uniform circle onto a narrow target", listed=False),
        # potential maps: the flat ones (SE(2), T^d, R^n) certified c-concave by hessian_bound() < 1 (0.9 here),
        # SO(3) by sampled Hessians below 0.85 and the cyclical-monotonicity check
        _potential("so3_haar", so3, _haar(so3), "Haar", 0.3, 1.0, 0),
        _potential("so3_concentrated", so3, _gaussian(so3, [0.3, -0.2, 0.5], 0.3),
                   "exp_R0(0.3 N(0, I)), R0 = exp(0.3, -0.2, 0.5)", 0.3, 1.0, 1),
        _potential("se2", se2, _gaussian(se2, [0.0, 0.0, 0.0], [0.5, 0.5, 0.5]), "N(0, 0.5^2 I)", 0.1, 1.12, 2),
        _potential("t2", t2, _gaussian(t2, 0.0, 0.6), "wrapped N(0, 0.6^2 I)", 0.1, 0.67, 3),
        _potential("t8", t8, _gaussian(t8, 0.0, 0.6), "wrapped N(0, 0.6^2 I)", 0.1, 0.82, 4),
        _potential("r8", r8, _gaussian(r8, 0.0, 1.0), "N(0, I)", 0.4, 1.0, 5),
        _potential("so3_haar_b", so3, _haar(so3), "Haar", 0.3, 1.0, 10, listed=False),
        _potential("so3_concentrated_b", so3, _gaussian(so3, [-1.0, 0.5, 0.2], 0.4),
                   "exp_R0(0.4 N(0, I)), R0 = exp(-1, 0.5, 0.2)", 0.3, 1.0, 11, listed=False),
        _potential("se2_b", se2, _gaussian(se2, [1.0, -0.5, 2.0], [0.4, 0.7, 0.6]),
                   "N((1, -0.5, 2), diag(0.4, 0.7, 0.6)^2)", 0.1, 0.71, 12, listed=False),
        _potential("t4_b", t4, _gaussian(t4, 1.0, 0.6), "wrapped N(1, 0.6^2 I)", 0.1, 0.66, 13, listed=False),
        _potential("t8_b", t8, _gaussian(t8, 2.0, 0.5), "wrapped N(2, 0.5^2 I)", 0.1, 0.75, 15, listed=False),
        _potential("r4_b", r4, _gaussian(r4, 1.0, 0.7), "N(1, 0.7^2 I)", 0.3, 1.2, 16, listed=False),
    ]
    return {c.name: c for c in cases}
