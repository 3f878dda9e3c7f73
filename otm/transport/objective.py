"""The max-min objective of eq. (max-min-OT) and its conditional form (max-min-OT-FPF).

J(phi, U) = E_{z~P}[phi(z)] + E_{z'~Q}[ c(exp_{z'}(-U(z')), z') - phi(exp_{z'}(-U(z'))) ]

with c = d^2 / 2 from the true geodesic distance between the end points (not |U|^2 / 2,
which differs once |U| passes the injectivity radius). phi maximises, U minimises.
For conditional maps every network also reads the observation y of its sample.
"""

from __future__ import annotations

import torch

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


def dual_objective(manifold: Manifold, phi, field, p, q, p_cond=None, q_cond=None) -> torch.Tensor:
    """The full max-min objective J(phi, U) on one batch (one value per stacked run)."""
    return phi(p, p_cond).mean(-1) + inner_objective(manifold, phi, field, q, q_cond)
