"""The entropic c-transform part of the potential: phi = phi_eps (+ network), T = exp(-grad phi).

phi_eps(x) = -eps log sum_j m_j exp((psi_j - c(x, y_j)) / eps)

over target atoms y_j with masses m_j and a target-side dual psi. Its gradient is
-sum_j w_j(x) log_x y_j with w(x) = softmax_j((psi_j - c(x, y_j)) / eps + log m_j), so
exp_x(-grad phi_eps(x)) is the barycentric projection exp_x(sum_j w_j(x) log_x y_j): the entropic map
estimator of Pooladian & Niles-Weed (2021), a map of the paper's form that can turn sharply where the
optimal map splits (phi's concave kink there is the min over atoms), which a smooth network cannot.

psi is the dual of the exact discrete OT problem between the training samples, so a split point of
the map sits where the samples put it:

* on the circle, between every source and every target sample (the first min(n_P, n_Q) of each), from
  the exact circle solver's plan in O(n log n) (:func:`circle_dual`); each point's sum then runs over
  the atoms around its own (:class:`EntropicPotential`'s window), so the part costs ~100 atoms a point;
* elsewhere, between ``max_sources`` source samples and the target samples quantised onto ``atoms`` of
  them (each atom carries the share of target samples nearest to it), by POT's LP, every atom summed.

eps is ``eps`` times the median, over the source samples, of the gap between the best and second-best
atom's score psi_j - c(x, y_j): neighbouring atoms blend across a cell, and a split (where the scores
of atoms a gap apart cross at a rate of the gap's size) stays sharp.
"""

from __future__ import annotations

import logging
import math
import time

import numpy as np
import torch
from torch import nn

from otm.transport.exact_solvers import circle_shift, exact_solver
from otm.manifolds import Circle, Manifold
from otm.registry import Registry

log = logging.getLogger(__name__)

#: at most this many (point, atom) pairs per block of the pairwise work
_BLOCK = 1 << 22
#: atoms on each side of a point's best one in the circle's windowed sums
_CIRCLE_WINDOW = 48


def _row_blocks(n: int, m: int):
    rows = max(1, _BLOCK // max(1, m))
    for i in range(0, n, rows):
        yield slice(i, min(n, i + rows))


@torch.no_grad()
def quantise(manifold: Manifold, samples: torch.Tensor, atoms: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(atoms, masses): the first ``atoms`` samples (i.i.d., so a sample) and the share of all samples
    nearest to each (the empirical measure moved onto them; masses sum to 1)."""
    y = samples[:atoms]
    idx = torch.cat([manifold.pairwise_sq_dist(samples[b], y).argmin(-1) for b in _row_blocks(samples.shape[0],
                                                                                              y.shape[0])])
    return y, torch.bincount(idx, minlength=y.shape[0]).double() / samples.shape[0]


def weighted_dual(manifold: Manifold, sources: torch.Tensor, atoms: torch.Tensor,
                  masses: torch.Tensor) -> tuple[torch.Tensor, np.ndarray]:
    """(psi, cost): the target-side dual of the exact OT problem from the uniform measure on ``sources``
    to ``masses`` on ``atoms`` (POT's LP), and the float64 cost matrix it was solved on."""
    import ot  # POT, imported where it is used: it costs a second of start-up (scipy.stats)

    cost = np.empty((sources.shape[0], atoms.shape[0]))
    for b in _row_blocks(sources.shape[0], atoms.shape[0]):
        cost[b] = 0.5 * manifold.pairwise_sq_dist(sources[b].double(), atoms.double()).cpu().numpy()
    n = cost.shape[0]
    b = masses.cpu().numpy()
    _, info = ot.emd(np.full(n, 1.0 / n), b / b.sum(), cost, numItermax=100_000_000, log=True)
    if info.get("warning"):
        raise RuntimeError(f"the entropic part's LP did not converge: {info['warning']}")
    return torch.as_tensor(info["v"], dtype=torch.float64), cost


class EntropicPotential(nn.Module):
    """phi_eps(z) = -eps log sum_j exp((score_j - c(z, y_j)) / eps), score_j = psi_j + eps log m_j.

    Points z of any leading shape; the atoms, scores and eps are buffers (they travel in checkpoints).

    On the circle each point's sum runs over the 2 ``window`` + 1 atoms around its best one, in the
    atoms' angular order (``lookup_angles``, ``lookup_atoms``: sorted source samples and each one's
    atom, from the circle's exact plan): the c-transform's cells are arcs in that order (the
    map is monotone), so the atoms a point weighs are its best one's neighbours, the two edges of a
    gap in the target included; the rest weigh below exp(-window^2 / eps) of them. This makes a point
    cost 2 window + 1 atoms instead of all of them.
    """

    def __init__(self, manifold: Manifold, atoms: torch.Tensor, score: torch.Tensor, eps: float,
                 window: int = 0):
        super().__init__()
        self.manifold = manifold
        # float64 whatever the default dtype: eps is ~1e-7 of costs ~1 on S1, below float32's resolution
        self.register_buffer("atoms", atoms.detach().double().clone())
        self.register_buffer("score", score.detach().double().clone())
        self.register_buffer("eps", torch.tensor(float(eps), dtype=torch.float64))
        self.window = int(window)
        if self.window:
            self.register_buffer("lookup_angles", torch.zeros(0, dtype=torch.float64))
            self.register_buffer("lookup_atoms", torch.zeros(0, dtype=torch.long))
            self.register_buffer("offsets", torch.arange(-self.window, self.window + 1))

    def _dense_scores(self, z: torch.Tensor) -> torch.Tensor:
        c = 0.5 * self.manifold.pairwise_sq_dist(z.double(), self.atoms)
        return (self.score - c) / self.eps

    def _window_scores(self, z: torch.Tensor) -> torch.Tensor:
        z = z.double()
        k = torch.searchsorted(self.lookup_angles, z).clamp_max(self.lookup_angles.shape[0] - 1)
        idx = torch.remainder(self.lookup_atoms[k][:, None] + self.offsets, self.atoms.shape[0])
        c = 0.5 * self.manifold.sq_dist(z[:, None].expand_as(idx), self.atoms[idx])
        return (self.score[idx] - c) / self.eps

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        m = self.manifold
        lead = z.shape[:z.dim() - len(m.point_shape)]
        flat = z.reshape(-1, *m.point_shape)
        s = self._window_scores(flat) if self.window else self._dense_scores(flat)
        return (-self.eps * torch.logsumexp(s, -1)).reshape(lead).to(z.dtype)


@torch.no_grad()
def circle_dual(manifold: Circle, sources: torch.Tensor, targets: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """(sorted sources, sorted targets as atoms, psi, each sorted source's atom): the exact OT problem between
    the uniform measures on n sources and n targets, solved on the circle in O(n log n).

    The optimal plan is the cyclic shift of the ranks by k (:func:`otm.transport.exact_solvers.circle_shift`): source i
    goes to atom (i - k) mod n. Atom j and its successor, held by sources a and a + 1, need
    c(x_(a+1), y_(j+1)) - c(x_(a+1), y_j) <= psi_(j+1) - psi_j <= c(x_a, y_(j+1)) - c(x_a, y_j) (each source
    keeps its atom against the neighbour); one share lambda of each interval's width closes the cycle,
    and lambda lies in [0, 1] because shifting k by one does not lower the cost. On the circle (a
    monotone plan, displacements below pi) the neighbours' conditions give every pair's.
    """
    xs = torch.sort(sources.detach().double().reshape(-1)).values
    ys = torch.sort(targets.detach().double().reshape(-1)).values
    n = xs.shape[0]
    if ys.shape[0] != n:
        raise ValueError(f"circle_dual needs as many sources as targets, got {n} and {ys.shape[0]}")
    alpha, _ = circle_shift(xs.cpu().numpy(), ys.cpu().numpy())
    k = round(alpha * n)
    j = torch.arange(n)
    held = torch.remainder(j + k, n)            # the source holding atom j
    nxt = torch.remainder(j + 1, n)
    a, b = xs[held], xs[torch.remainder(held + 1, n)]

    def c(x, y):
        return 0.5 * manifold.sq_dist(x, y)

    lower = c(b, ys[nxt]) - c(b, ys)
    upper = c(a, ys[nxt]) - c(a, ys)
    lam = float((-lower.sum() / (upper - lower).sum()).clamp(0.0, 1.0))
    steps = lower + lam * (upper - lower)
    psi = torch.cat([steps.new_zeros(1), torch.cumsum(steps, 0)[:-1]])
    best = torch.remainder(torch.arange(n) - k, n)  # sorted source i's atom
    return xs, ys, psi, best


def fit_entropic_potential(manifold: Manifold, sources: torch.Tensor, targets: torch.Tensor, atoms: int,
                           max_sources: int, eps: float) -> EntropicPotential:
    """The entropic part from training samples of P (``sources``) and Q (``targets``): see the module."""
    t0 = time.perf_counter()
    from_dual = SAMPLE_DUALS.lookup(manifold)
    if from_dual is not None:
        return from_dual(manifold, sources, targets, eps, t0)
    src = sources[:max_sources].detach().cpu()
    y, masses = quantise(manifold, targets.detach().cpu(), atoms)
    psi, cost = weighted_dual(manifold, src, y, masses)
    # the median gap between each source sample's best and second-best atom score
    score = psi.numpy()[None, :] - cost
    top2 = -np.partition(-score, 1, axis=1)[:, :2]
    gap = float(np.median(top2[:, 0] - top2[:, 1]))
    value = eps * max(gap, 1e-12)
    part = EntropicPotential(manifold, y, psi + value * torch.log(masses.clamp_min(1e-300)), value)
    log.info("entropic part: %d atoms, LP on %d source samples, eps %.3g (%.3g x the median score gap), %.1f s",
             y.shape[0], src.shape[0], value, eps, time.perf_counter() - t0)
    return part.to(sources.device)


#: manifold class -> ``fn(manifold, sources, targets, eps, t0)``: the entropic part from the exact dual of every
#: training sample, where the class has a solver fast enough for that (``@SAMPLE_DUALS.register(cls)``);
#: other manifolds take the LP on quantised atoms
SAMPLE_DUALS: Registry = Registry("exact sample dual of the entropic part")


@SAMPLE_DUALS.register(Circle)
def _circle_potential(manifold: Circle, sources: torch.Tensor, targets: torch.Tensor, eps: float,
                      t0: float) -> EntropicPotential:
    """The circle's entropic part: every training sample (the first min(n_P, n_Q) of each), :func:`circle_dual`."""
    n = min(sources.shape[0], targets.shape[0])
    xs, ys, psi, best = circle_dual(manifold, sources[:n].cpu(), targets[:n].cpu())
    # the gap between a source's score for its atom and for the better of the atom's two neighbours
    def score(idx):
        return psi[idx] - 0.5 * manifold.sq_dist(xs, ys[idx])

    own = score(best)
    other = torch.maximum(score(torch.remainder(best + 1, n)), score(torch.remainder(best - 1, n)))
    gap = float(torch.median(own - other).clamp_min(1e-300))
    value = eps * gap
    part = EntropicPotential(manifold, ys, psi - value * math.log(n), value, _CIRCLE_WINDOW)
    part.lookup_angles, part.lookup_atoms = xs, best
    log.info("entropic part: the exact circle dual of %d x %d samples, eps %.3g (%.3g x the median score gap), "
             "%.1f s", n, n, value, eps, time.perf_counter() - t0)
    return part.to(sources.device)


def uses_entropic(network, manifold) -> bool:
    """Whether a transport potential on ``manifold`` gets the entropic part, by ``network.entropic``
    (auto: on a manifold of dimension 1 with a fast exact OT solver, the circle, whose plan gives the
    dual of every sample)."""
    if network.entropic != "auto":
        return bool(network.entropic)
    return manifold.tangent_dim == 1 and exact_solver(manifold) is not None
