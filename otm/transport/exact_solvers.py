"""Exact optimal-transport references (numpy / POT), for the cost c = d^2 / 2.

* :func:`circle_ot`: exact OT between two empirical measures on S1 of any sizes, in
  O((n + m) log(n + m)), with the optimal map. On the circle with a convex cost the
  optimal plan is the monotone one after an optimal shift of the lifted CDF
  (Delon, Salomon & Sobolevski 2010; Rabin, Delon & Gousseau 2011)::

      W2^2 = min_alpha  int_0^1 (F^{-1}(u) - G^{-1}(u - alpha))^2 du,
      T(x) = G^{-1}(F(x) - alpha*)  mod 2pi,

  with F^{-1}, G^{-1} the source / target quantiles lifted to R by
  G^{-1}(u + 1) = G^{-1}(u) + 2pi. For empirical measures the objective is piecewise
  linear and convex in alpha; it is evaluated exactly in closed form (antiderivatives
  of the step quantile, no merge or sort per evaluation) and minimised by Brent's method.
* :func:`discrete_ot_cost`: the exact LP (POT ``emd2``) between uniform empirical
  measures on any manifold, on a subsample when the sets are large.
* :func:`exact_transport`: the fast exact solver of a manifold class, from
  :data:`EXACT_SOLVERS` (looked up through the class MRO, so subclasses inherit it;
  the circle's is :func:`circle_ot`), or None where the class has none.
"""

from __future__ import annotations

import logging
import math
import warnings
from typing import Callable

import numpy as np
import torch

from otm.manifolds import Circle, Manifold
from otm.registry import Registry

log = logging.getLogger(__name__)

TWO_PI = 2.0 * math.pi


def _wrap(a: np.ndarray) -> np.ndarray:
    """Angles into [0, 2pi) (np.mod can return exactly 2pi for tiny negatives)."""
    a = np.mod(np.asarray(a, dtype=np.float64), TWO_PI)
    a[a >= TWO_PI] = 0.0
    return a


class _LiftedStepQuantile:
    """Step quantile Q(v) = s[floor(v m) mod m] + 2pi floor(v) of sorted angles s, on all of R.

    Provides the antiderivatives H = int_0^v Q and K = int_0^v Q^2 in closed form.
    """

    def __init__(self, s: np.ndarray):
        self.s = s
        self.m = m = len(s)
        self.s_over_m = s / m
        self.cum1 = np.concatenate([[0.0], np.cumsum(s)]) / m      # int_0^{k/m} Q0
        self.cum2 = np.concatenate([[0.0], np.cumsum(s * s)]) / m  # int_0^{k/m} Q0^2
        self.a1 = self.cum1[-1]
        self.a2 = self.cum2[-1]

    def H_sorted(self, v: np.ndarray) -> np.ndarray:
        """H at ascending points v, one integer period q = floor(v) at a time (hot loop)."""
        m = self.m
        out = np.empty_like(v)
        q_lo, q_hi = int(np.floor(v[0])), int(np.floor(v[-1]))
        cuts = np.searchsorted(v, np.arange(q_lo + 1, q_hi + 1, dtype=np.float64), "left")
        starts = np.concatenate([[0], cuts]).astype(np.int64)
        ends = np.concatenate([cuts, [len(v)]]).astype(np.int64)
        for q, a, b in zip(range(q_lo, q_hi + 1), starts, ends):
            if b <= a:
                continue
            rm = (v[a:b] - q) * m                      # r m, r = v - q in [0, 1)
            k = rm.astype(np.int64)
            np.minimum(k, m - 1, out=k)
            h = np.take(self.cum1, k)
            if q != 0:
                # whole periods p = 0..q-1 of (a1 + 2pi p), plus the 2pi q lift on [q, v);
                # the polynomial form is also the signed integral for negative q
                h += q * self.a1 + math.pi * q * (q - 1.0)
                h += (TWO_PI * q / m) * rm
            rm -= k
            rm *= np.take(self.s_over_m, k)
            h += rm
            out[a:b] = h
        return out

    def K(self, v: float) -> float:
        q = math.floor(v)
        r = v - q
        k = min(int(r * self.m), self.m - 1)
        dr = r - k / self.m
        h0 = self.cum1[k] + self.s[k] * dr
        k0 = self.cum2[k] + self.s[k] ** 2 * dr
        periods = (q * self.a2 + 4.0 * math.pi * self.a1 * q * (q - 1.0) / 2.0
                   + 4.0 * math.pi ** 2 * (q - 1.0) * q * (2.0 * q - 1.0) / 6.0)
        return float(periods + k0 + 4.0 * math.pi * q * h0 + 4.0 * math.pi ** 2 * q * q * r)


def _shift_objective(xs: np.ndarray, ys: np.ndarray) -> Callable[[float], float]:
    """phi(alpha) = int_0^1 (F^{-1}(u) - G^{-1}(u - alpha))^2 du, exact for step quantiles."""
    fq, gq = _LiftedStepQuantile(xs), _LiftedStepQuantile(ys)
    n, m = len(xs), len(ys)
    # Expand the square and sum the cross term over the atoms of the smaller set. Only the
    # squared difference is 1-periodic in u, so with the shift moved onto F (second form,
    # phi = int_0^1 (F^{-1}(w + alpha) - G^{-1}(w))^2 dw) the squared terms move too.
    if n <= m:
        grid = np.arange(n + 1) / n

        def phi(alpha: float) -> float:
            g2 = gq.K(1.0 - alpha) - gq.K(-alpha)
            cross = float(np.dot(xs, np.diff(gq.H_sorted(grid - alpha))))
            return fq.a2 + g2 - 2.0 * cross
    else:
        grid = np.arange(m + 1) / m

        def phi(alpha: float) -> float:
            f2 = fq.K(1.0 + alpha) - fq.K(alpha)
            cross = float(np.dot(ys, np.diff(fq.H_sorted(grid + alpha))))
            return f2 + gq.a2 - 2.0 * cross

    return phi


def circle_shift(xs: np.ndarray, ys: np.ndarray) -> tuple[float, float]:
    """(alpha*, cost): the optimal shift of the lifted quantiles between sorted angle sets and the optimal
    cost (half the squared W2 distance); for equal sizes n, alpha* = k / n and source rank i goes to target
    rank (i - k) mod n."""
    n, m = len(xs), len(ys)
    phi = _shift_objective(xs, ys)
    # phi is convex (Delon et al. 2010) and its minimiser lies in (-1, 1); the coarse scan
    # only guards the bracket, Brent does the work.
    grid = np.linspace(-1.0, 1.0, 5)
    vals = np.array([phi(a) for a in grid])
    i = int(np.argmin(vals))
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]
    from scipy.optimize import minimize_scalar

    res = minimize_scalar(phi, bounds=(lo, hi), method="bounded",
                          options={"xatol": 1e-12, "maxiter": 500})
    alpha, best = float(res.x), float(res.fun)
    if vals[i] < best:
        alpha, best = float(grid[i]), float(vals[i])
    # phi is piecewise linear with its kinks, hence a minimiser, on the lattice
    # (i m - j n) / (n m) = k / lcm(n, m): snap to it unless that is worse by more than
    # round-off (phi is only accurate to ~1e-14 relative).
    lcm = math.lcm(n, m)
    k0 = round(alpha * lcm)
    snaps = [(phi(k / lcm), k / lcm) for k in (k0 - 1, k0, k0 + 1)]
    val, snapped = min(snaps)
    if val <= best + 1e-11 * max(1.0, abs(best)):
        alpha, best = snapped, val
    return alpha, 0.5 * max(best, 0.0)


def circle_ot(source: np.ndarray, target: np.ndarray
              ) -> tuple[float, Callable[[np.ndarray], np.ndarray]]:
    """Exact OT on S1 for c = d^2/2 between the uniform empirical measures of two angle sets.

    Returns ``(cost, map_fn)``: the optimal cost (half the squared W2 distance) and the
    optimal map T(x) = G^{-1}(F(x) - alpha*) mod 2pi as a function of source angles.
    ``map_fn`` uses the CDF / quantile interpolated linearly between the atoms' mid
    ranks, so on the source atoms themselves (equal sizes, distinct angles) it returns
    the optimal assignment, and on new points it is a continuous monotone map. Tied
    source angles all go to one point. For unequal sizes a deterministic map cannot
    split atoms, so its push-forward of the source sample only approximates the target.
    """
    xs = np.sort(_wrap(np.ravel(source)))
    ys = np.sort(_wrap(np.ravel(target)))
    n, m = len(xs), len(ys)
    if n == 0 or m == 0:
        raise ValueError(f"circle_ot needs non-empty samples, got {n} and {m} points")
    alpha, cost = circle_shift(xs, ys)

    # periodic extensions for the interpolation through mid ranks (i + 1/2) / n
    xe = np.concatenate([[xs[-1] - TWO_PI], xs, [xs[0] + TWO_PI]])
    ye = np.concatenate([[ys[-1] - TWO_PI], ys, [ys[0] + TWO_PI]])

    def map_fn(z: np.ndarray) -> np.ndarray:
        z = np.asarray(z, dtype=np.float64)
        zw = _wrap(z.ravel())
        order = np.argsort(zw)  # sorted queries make the search cache-friendly (~8x)
        zs = zw[order]
        right = np.searchsorted(xs, zs, "right")   # xs[right-1] <= z < xs[right]
        lo_x, hi_x = xe[right], xe[right + 1]
        u = (right - 0.5 + (zs - lo_x) / (hi_x - lo_x)) / n
        hit = zs == lo_x
        if hit.any():  # atoms (incl. ties) take the middle of their jump of F
            left = np.searchsorted(xs, zs[hit], "left")
            u[hit] = 0.5 * (left + right[hit]) / n
        w = np.mod(u - alpha, 1.0) * m - 0.5       # target mid ranks sit at integer w
        j = np.clip(np.floor(w).astype(np.int64), -1, m - 1)
        frac = w - j
        y0 = ye[j + 1]
        out = np.empty_like(zs)
        out[order] = _wrap(y0 + frac * (ye[j + 2] - y0))
        return out.reshape(z.shape)

    log.debug("circle_ot: n=%d m=%d alpha*=%.12g cost=%.10g", n, m, alpha, cost)
    return cost, map_fn


def discrete_ot_cost(manifold, x: torch.Tensor, y: torch.Tensor, max_n: int = 3000,
                     generator: torch.Generator | None = None) -> float:
    """Exact LP OT cost (POT ``emd2``, uniform weights) for c = d^2/2 between two samples.

    Each set larger than ``max_n`` is first subsampled to ``max_n`` points without
    replacement (using ``generator``).
    """
    def subsample(z: torch.Tensor) -> torch.Tensor:
        if z.shape[0] <= max_n:
            return z
        idx = torch.randperm(z.shape[0], generator=generator)[:max_n]
        return z[idx.to(z.device)]

    x = subsample(x.detach()).double()
    y = subsample(y.detach()).double()
    n, m = x.shape[0], y.shape[0]
    if n == 0 or m == 0:
        raise ValueError(f"discrete_ot_cost needs non-empty samples, got {n} and {m} points")
    npt = max(1, math.prod(manifold.point_shape))
    # rows per chunk so one chunk's broadcast points stay around 2^22 numbers
    rows = max(1, (1 << 22) // (m * npt))
    cost = np.empty((n, m), dtype=np.float64)
    with torch.no_grad():
        for i in range(0, n, rows):
            block = 0.5 * manifold.sq_dist(x[i:i + rows, None], y[None, :])
            cost[i:i + rows] = block.cpu().numpy()
    a = np.full(n, 1.0 / n)
    b = np.full(m, 1.0 / m)
    import ot  # POT, imported where it is used: it costs a second of start-up (scipy.stats)

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        value, info = ot.emd2(a, b, cost, numItermax=10_000_000, log=True)
    if info.get("warning") or caught:
        msg = info.get("warning") or "; ".join(str(w.message) for w in caught)
        log.warning("discrete_ot_cost: POT emd2 on %d x %d may be inexact: %s", n, m, msg)
    return float(value)


# ---- per-manifold fast exact solvers ---------------------------------------------------

#: ``(cost, map_fn)``: the optimal cost and the optimal map on source points (torch in, torch out)
ExactResult = tuple[float, Callable[[torch.Tensor], torch.Tensor]]
#: ``solver(manifold, source, target) -> ExactResult`` for uniform empirical measures
ExactSolver = Callable[[Manifold, torch.Tensor, torch.Tensor], ExactResult]

#: manifold class -> fast exact OT solver ``fn(manifold, source, target)`` (``@EXACT_SOLVERS.register(cls)``)
EXACT_SOLVERS: Registry[ExactSolver] = Registry("exact OT solver")


def exact_solver(manifold) -> ExactSolver | None:
    """The registered exact solver of the manifold's class (nearest in its MRO), or None."""
    return EXACT_SOLVERS.lookup(manifold)


def exact_transport(manifold, source: torch.Tensor, target: torch.Tensor) -> ExactResult | None:
    """Exact OT between large samples where the manifold's class has a fast solver.

    Returns ``(cost, map_fn)`` with ``map_fn`` the optimal map on source points, or None
    where no exact solver is registered (then the caller falls back to
    :func:`discrete_ot_cost` on a subsample).
    """
    solver = exact_solver(manifold)
    return None if solver is None else solver(manifold, source, target)


@EXACT_SOLVERS.register(Circle)
def _circle_exact_transport(manifold: Circle, source: torch.Tensor, target: torch.Tensor) -> ExactResult:
    cost, map_fn = circle_ot(source.detach().cpu().double().numpy(),
                             target.detach().cpu().double().numpy())

    def apply(z: torch.Tensor) -> torch.Tensor:
        out = map_fn(z.detach().cpu().double().numpy())
        return torch.as_tensor(np.asarray(out), dtype=z.dtype, device=z.device)

    return cost, apply
