"""Transport maps from a trained (phi, U) pair: T = exp(-grad phi), T^-1 = exp(-U)."""

from __future__ import annotations

import torch

from otm.manifolds import Manifold


class TransportMap:
    """T(z) = exp_z(-grad phi(z)) and T^-1(z') = exp_z'(-U(z')); trajectories are geodesics."""

    def __init__(self, manifold: Manifold, phi, field):
        self.manifold, self.phi, self.field = manifold, phi, field

    def velocity(self, z: torch.Tensor, y=None) -> torch.Tensor:
        """-grad phi(z): the initial velocity of the optimal geodesic from z."""
        return -self.manifold.riemannian_grad(lambda w: self.phi(w, y), z)

    def forward(self, z: torch.Tensor, y=None) -> torch.Tensor:
        """Push source points to the target: exp_z(-grad phi(z))."""
        return self.manifold.exp(z, self.velocity(z, y)).detach()

    @torch.no_grad()
    def backward(self, z: torch.Tensor, y=None) -> torch.Tensor:
        """Pull target points back to the source: exp_z'(-U(z'))."""
        return self.manifold.exp(z, -self.field(z, y))

    def trajectory(self, z: torch.Tensor, t: torch.Tensor, y=None) -> torch.Tensor:
        """X(t) = exp_z(-t grad phi(z)) (eq. optimal-trajectory), shape (len(t), *z.shape)."""
        return self.manifold.geodesic(z, self.velocity(z, y), t).detach()
