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
                 input_gain: float = 1.0, runs: int = 1, standardise_state: bool = False):
        super().__init__()
        self.manifold = manifold
        self.cond_dim = int(cond_dim)
        self.standardises_state = bool(standardise_state)
        self.body = ResidualMLP(manifold.embed_dim + self.cond_dim, out_dim, width, blocks, activation,
                                zero_init, input_gain, runs)
        # observations enter standardised, (y - shift) / scale, so the network sees them on
        # the scale of the embedding whatever the sensor's units; buffers travel in checkpoints
        if self.cond_dim:
            self.register_buffer("cond_shift", torch.zeros(self.runs, self.cond_dim))
            self.register_buffer("cond_scale", torch.ones(self.runs, self.cond_dim))
        # optionally the embedded point too, (embed(z) - shift) / scale, and the output on the
        # particles' spread: a filter re-centres its networks on each update's particles, wherever
        # they have moved and however far they have contracted, so a warm start carries over
        if self.standardises_state:
            self.register_buffer("state_shift", torch.zeros(self.runs, manifold.embed_dim))
            self.register_buffer("state_scale", torch.ones(self.runs, manifold.embed_dim))
            self.register_buffer("out_scale", torch.ones(self.runs, out_dim))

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

    @torch.no_grad()
    def standardise_state(self, z: torch.Tensor) -> None:
        """Set each run's embedding shift and scale to the mean and std of embed(z) (a filter's particles).

        z: (N, *point) for one run, or (runs, N, *point). Components that do not vary keep scale 1.
        """
        m = self.manifold
        z = z.reshape(self.runs, -1, *m.point_shape)
        e = m.embed(z).to(self.state_shift)
        std = e.std(1)
        self.state_shift.copy_(e.mean(1))
        self.state_scale.copy_(torch.where(std > 1e-6, std, torch.ones_like(std)))
        # the spread in tangent coordinates about each run's mean point sets the output's scale
        base = m.mean(z).unsqueeze(1).expand_as(z)
        spread = m.log(base, z).std(1).to(self.out_scale)                     # (runs, tangent_dim)
        spread = torch.where(spread > 1e-6, spread, spread.max(-1, keepdim=True).values.clamp_min(1e-6))
        self.out_scale.copy_(self.output_scale(spread))

    def output_scale(self, spread: torch.Tensor) -> torch.Tensor:
        """(runs, out_dim) output factors from the particles' tangent spread (runs, tangent_dim)."""
        raise NotImplementedError

    def scaled(self, out: torch.Tensor) -> torch.Tensor:
        """The body's output times out_scale (when the state is standardised)."""
        if not self.standardises_state:
            return out
        scale = self.out_scale if out.dim() == 2 else self.out_scale[:, None]
        return out * scale

    def features(self, z: torch.Tensor, y: torch.Tensor | None) -> torch.Tensor:
        """[embed(z), (y - shift) / scale] with leading dims (B,) or (runs, B)."""
        x = self.manifold.embed(z)
        if self.standardises_state:
            lead = x.shape[:-1]
            shift, scale = self.state_shift, self.state_scale
            if len(lead) == 2:
                shift, scale = shift[:, None], scale[:, None]
            x = (x - shift) / scale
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

    def output_scale(self, spread):
        # grad phi is a displacement: phi scales with the square of the spread
        return spread.square().mean(-1, keepdim=True)

    def forward(self, z, y=None):
        return self.scaled(self.body(self.features(z, y))).squeeze(-1)


class VectorField(_ManifoldNet):
    """Tangent field U(z[, y]) in Lie-algebra coordinates (R^tangent_dim).

    With ``affine_part`` (conditional fields only) U = U_lin + the network, where
    U_lin(z, y) = v - (A v + B (y - y_bar) + c), v = log_base(z): the map z -> exp_base(A v + B (y - y_bar) + c)
    that :meth:`set_affine_part` fits (a filter's Gaussian OT map of each update), so the network
    learns what the Gaussian map misses.
    """

    def __init__(self, manifold: Manifold, cond_dim: int = 0, affine_part: bool = False, **kw):
        super().__init__(manifold, manifold.tangent_dim, cond_dim, **kw)
        self.has_affine_part = bool(affine_part) and self.cond_dim > 0
        if self.has_affine_part:
            d = manifold.tangent_dim
            self.register_buffer("aff_base", manifold.origin().expand(self.runs, *manifold.point_shape).clone())
            self.register_buffer("aff_a", torch.eye(d).expand(self.runs, d, d).clone())
            self.register_buffer("aff_b", torch.zeros(self.runs, d, self.cond_dim))
            self.register_buffer("aff_ybar", torch.zeros(self.runs, self.cond_dim))
            self.register_buffer("aff_c", torch.zeros(self.runs, d))

    @torch.no_grad()
    def set_affine_part(self, base, a, b, ybar, c) -> None:
        """The Gaussian part: base (runs, *point), A (runs, d, d), B (runs, d, m), y_bar (runs, m), c (runs, d)."""
        for buf, v in ((self.aff_base, base), (self.aff_a, a), (self.aff_b, b), (self.aff_ybar, ybar),
                       (self.aff_c, c)):
            buf.copy_(v.reshape(buf.shape).to(buf))

    def affine_part(self, z: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        m = self.manifold
        lead = z.shape[:z.dim() - len(m.point_shape)]
        base, a, b, ybar, c = self.aff_base, self.aff_a, self.aff_b, self.aff_ybar, self.aff_c
        if len(lead) == 2:
            base, ybar, c = base[:, None], ybar[:, None], c[:, None]
        else:
            a, b = a[0], b[0]
        v = m.log(base.expand_as(z), z)
        dy = y.reshape(*lead, self.cond_dim).to(v) - ybar
        w = v @ a.transpose(-1, -2) + dy @ b.transpose(-1, -2) + c
        return v - w

    def output_scale(self, spread):
        return spread

    def forward(self, z, y=None):
        out = self.scaled(self.body(self.features(z, y)))
        return out + self.affine_part(z, y) if self.has_affine_part else out
