"""The two networks of the max-min problem: a potential phi and a tangent vector field U.

Both read a point through the manifold's embedding (the input layer) and, for
conditional maps, the observation y concatenated to it.
"""

from __future__ import annotations

import torch
from torch import nn

from otm.manifolds import Manifold
from otm.networks.mlp import ResidualMLP


class _ManifoldNet(nn.Module):
    def __init__(self, manifold: Manifold, out_dim: int, cond_dim: int = 0, width: int = 32,
                 blocks: int = 2, activation: str = "celu", zero_init: bool = False,
                 input_gain: float = 1.0, runs: int = 1):
        super().__init__()
        self.manifold = manifold
        self.cond_dim = int(cond_dim)
        self.body = ResidualMLP(manifold.embed_dim + self.cond_dim, out_dim, width, blocks, activation,
                                zero_init, input_gain, runs)
        # observations enter standardised, (y - shift) / scale, so the network sees them on
        # the scale of the embedding whatever the sensor's units; buffers travel in checkpoints
        if self.cond_dim:
            self.register_buffer("cond_shift", torch.zeros(self.runs, self.cond_dim))
            self.register_buffer("cond_scale", torch.ones(self.runs, self.cond_dim))

    @property
    def runs(self) -> int:
        """Number of stacked independent networks."""
        return self.body.runs

    @torch.no_grad()
    def standardise_condition(self, y: torch.Tensor) -> None:
        """Set each run's observation shift and scale to the mean and std of its training observations.

        y: (N, cond_dim) for one run, or (runs, N, cond_dim).
        """
        y = y.reshape(self.runs, -1, self.cond_dim).to(self.cond_shift)
        self.cond_shift.copy_(y.mean(1))
        self.cond_scale.copy_(y.std(1).clamp_min(1e-12) if y.shape[1] > 1 else torch.ones_like(self.cond_scale))

    def features(self, z: torch.Tensor, y: torch.Tensor | None) -> torch.Tensor:
        """[embed(z), (y - shift) / scale] with leading dims (B,) or (runs, B)."""
        x = self.manifold.embed(z)
        if self.cond_dim:
            if y is None:
                raise ValueError("this network is conditional: pass the observation y")
            lead = x.shape[:-1]
            shift, scale = self.cond_shift, self.cond_scale
            if len(lead) == 2:
                shift, scale = shift[:, None], scale[:, None]
            y = (y.reshape(*lead, self.cond_dim).to(x) - shift) / scale
            x = torch.cat([x, y], dim=-1)
        return x


class Potential(_ManifoldNet):
    """Scalar potential phi(z[, y])."""

    def __init__(self, manifold: Manifold, cond_dim: int = 0, **kw):
        super().__init__(manifold, 1, cond_dim, **kw)

    def forward(self, z, y=None):
        return self.body(self.features(z, y)).squeeze(-1)


class VectorField(_ManifoldNet):
    """Tangent field U(z[, y]) in Lie-algebra coordinates (R^tangent_dim)."""

    def __init__(self, manifold: Manifold, cond_dim: int = 0, **kw):
        super().__init__(manifold, manifold.tangent_dim, cond_dim, **kw)

    def forward(self, z, y=None):
        return self.body(self.features(z, y))
