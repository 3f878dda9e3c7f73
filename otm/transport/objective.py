"""The max-min objective of eq. (max-min-OT) and its conditional form (max-min-OT-FPF).

J(phi, U) = E_{z~P}[phi(z)] + E_{z'~Q}[ c(exp_{z'}(-U(z')), z') - phi(exp_{z'}(-U(z'))) ]

with c = d^2 / 2 from the true geodesic distance between the end points (not |U|^2 / 2,
which differs once |U| passes the injectivity radius). phi maximises, U minimises.
For conditional maps every network also reads the observation y of its sample.

The phi-step may add a regulariser, :func:`lipschitz_excess` (weighted by
``optimizer.lipschitz_penalty``); it is not part of J, which the trainer reports without it.
Everything here composes with torch.func (the training steps differentiate these terms with
``grad_and_value``, eagerly and under torch.compile alike).
"""

from __future__ import annotations

import torch
from torch.func import grad

from otm.manifolds import Manifold


def pullback(manifold: Manifold, field, q: torch.Tensor, q_cond=None) -> torch.Tensor:
    """exp_{z'}(-U(z')): the candidate inverse image of target points."""
    return manifold.exp(q, -field(q, q_cond))


def inner_objective(manifold: Manifold, phi, field, q, q_cond=None) -> torch.Tensor:
    """E_Q[c(exp(-U), z') - phi(exp(-U))]: the part U minimises (= E_Q[phi^c]).

    The mean runs over the batch axis (the last of the leading dims): one value per stacked run.
    """
    moved = pullback(manifold, field, q, q_cond)
    cost = 0.5 * manifold.sq_dist(moved, q)
    return (cost - phi(moved, q_cond)).mean(-1)


def phi_step_terms(manifold: Manifold, field, q, q_cond=None) -> tuple[torch.Tensor, torch.Tensor]:
    """(exp_{z'}(-U(z')), E_Q[c]) with U held fixed: the phi-step's points and J's cost term (per run)."""
    with torch.no_grad():
        moved = pullback(manifold, field, q, q_cond)
        return moved, 0.5 * manifold.sq_dist(moved, q).mean(-1)


def phi_loss(phi, moved, p, p_cond=None, q_cond=None) -> torch.Tensor:
    """E_Q[phi(exp(-U))] - E_P[phi]: J's phi terms negated, which the phi-step minimises (per run)."""
    return phi(moved, q_cond).mean(-1) - phi(p, p_cond).mean(-1)


def riemannian_grad(manifold: Manifold, f, z: torch.Tensor) -> torch.Tensor:
    """Riemannian gradient of a scalar field f at points z, in tangent coordinates, in torch.func form.

    As :meth:`Manifold.riemannian_grad`: v -> f(exp_z(v)) differentiated at v = 0, the index raised
    with the inverse metric; differentiable itself (a gradient of a gradient under grad_and_value).
    f maps points (..., *point_shape) to values (...), each point's value depending on it alone.
    """
    v = torch.zeros(*z.shape[: z.dim() - len(manifold.point_shape)], manifold.tangent_dim,
                    dtype=z.dtype, device=z.device)
    g = grad(lambda v: f(manifold.exp(z, v)).sum())(v)
    return g / manifold.metric_diag().to(g)


def lipschitz_excess(manifold: Manifold, phi, p, p_cond, moved, q_cond) -> torch.Tensor:
    """E[relu(|grad phi|_g - diameter)^2] on both batches, the mean of the two (per run).

    An optimal phi moves no point farther than the diameter; unconstrained, the linear phi-objective
    can steepen phi without bound where U cannot follow (the concentrated SO(3) posterior: J ~ 1e9
    without, ~4 with it). The phi-step's regulariser, not a term of J.
    """
    metric = manifold.metric_diag()
    excess = []
    for z, c in ((p, p_cond), (moved, q_cond)):
        g = riemannian_grad(manifold, lambda w, c=c: phi(w, c), z)
        norm = ((g * g) * metric.to(g)).sum(-1).clamp_min(1e-12).sqrt()
        excess.append(torch.relu(norm - manifold.diameter).pow(2).mean(-1))
    return 0.5 * (excess[0] + excess[1])


def dual_objective(manifold: Manifold, phi, field, p, q, p_cond=None, q_cond=None) -> torch.Tensor:
    """The full max-min objective J(phi, U) on one batch (one value per stacked run)."""
    return phi(p, p_cond).mean(-1) + inner_objective(manifold, phi, field, q, q_cond)
