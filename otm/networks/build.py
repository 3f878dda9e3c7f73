"""The seeded pair (phi, U) of a run, from the network settings."""

from __future__ import annotations

import torch

from otm.manifolds import Manifold
from otm.networks.fields import Potential, VectorField
from otm.settings import NetworkSettings


def build_networks(manifold: Manifold, net: NetworkSettings, seed: int, device, cond_dim: int = 0,
                   runs: int = 1, standardise_state: bool = False,
                   affine_part: bool = False, reading=None) -> tuple[Potential, VectorField]:
    """phi and U seeded by ``torch.manual_seed(seed)`` on ``device``; ``runs`` of each stacked.

    ``cond_dim`` > 0: conditional networks reading an observation y in R^cond_dim next to the point;
    ``standardise_state``: networks that standardise the embedded point (a filter's re-centring);
    ``affine_part``: phi and U with the parts of a Gaussian (affine) map a filter fits at each update;
    ``reading``: a model's noiseless reading h, so that both networks also read the innovation y - h(z).
    """
    torch.manual_seed(seed)
    kw = net.body_kwargs(manifold.tangent_dim)
    phi = Potential(manifold, cond_dim=cond_dim, runs=runs, standardise_state=standardise_state,
                    affine_part=affine_part, reading=reading, **kw).to(device)
    field = VectorField(manifold, cond_dim=cond_dim, runs=runs, standardise_state=standardise_state,
                        affine_part=affine_part, reading=reading, **kw).to(device)
    return phi, field
