"""The seeded pair (phi, U) of a run, from the network settings."""

from __future__ import annotations

import torch

from otm.manifolds import Manifold
from otm.networks.fields import Potential, VectorField
from otm.settings import NetworkSettings


def build_networks(manifold: Manifold, net: NetworkSettings, seed: int, device, cond_dim: int = 0,
                   runs: int = 1) -> tuple[Potential, VectorField]:
    """phi and U seeded by ``torch.manual_seed(seed)`` on ``device``; ``runs`` of each stacked.

    ``cond_dim`` > 0: conditional networks reading an observation y in R^cond_dim next to the point.
    """
    torch.manual_seed(seed)
    kw = net.body_kwargs()
    phi = Potential(manifold, cond_dim=cond_dim, runs=runs, **kw).to(device)
    field = VectorField(manifold, cond_dim=cond_dim, runs=runs, **kw).to(device)
    return phi, field
