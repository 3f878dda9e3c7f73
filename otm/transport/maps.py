"""Transport maps from a trained (phi, U) pair: T = exp(-grad phi) (or a semi-discrete map), T^-1 = exp(-U)."""

from __future__ import annotations

from typing import Callable

import torch

from otm.manifolds import Manifold


class TransportMap:
    """T(z) = exp_z(-grad phi(z)) and T^-1(z') = exp_z'(-U(z')); trajectories are geodesics.

    ``forward``, when given, replaces the unconditional forward map (e.g. a
    :class:`~otm.transport.semi_discrete.SemiDiscreteMap`); the trajectories then follow the
    minimising geodesics to its images. Conditional maps (``y`` given) always use -grad phi.
    """

    def __init__(self, manifold: Manifold, phi, field, forward: Callable[[torch.Tensor], torch.Tensor] | None = None):
        self.manifold, self.phi, self.field, self.forward_rule = manifold, phi, field, forward

    def velocity(self, z: torch.Tensor, y=None) -> torch.Tensor:
        """The initial velocity of the optimal geodesic from z: -grad phi(z), or log_z(T(z))."""
        if self.forward_rule is not None and y is None:
            return self.manifold.log(z, self.forward_rule(z)).detach()
        return -self.manifold.riemannian_grad(lambda w: self.phi(w, y), z)

    def forward(self, z: torch.Tensor, y=None) -> torch.Tensor:
        """Push source points to the target."""
        if self.forward_rule is not None and y is None:
            return self.forward_rule(z).detach()
        return self.manifold.exp(z, self.velocity(z, y)).detach()

    @torch.no_grad()
    def backward(self, z: torch.Tensor, y=None) -> torch.Tensor:
        """Pull target points back to the source: exp_z'(-U(z'))."""
        return self.manifold.exp(z, -self.field(z, y))

    def trajectory(self, z: torch.Tensor, t: torch.Tensor, y=None) -> torch.Tensor:
        """X(t) = exp_z(t v(z)) (eq. optimal-trajectory), v the velocity above: shape (len(t), *z.shape)."""
        return self.manifold.geodesic(z, self.velocity(z, y), t).detach()
