"""The two networks of the max-min problem: a potential phi and a tangent vector field U.

Both read a point through the manifold's embedding (the input layer) and, for
conditional maps, the observation y concatenated to it.
"""

from __future__ import annotations

import torch
from torch import nn

from otm.manifolds import Manifold
from otm.networks.mlp import ResidualMLP


def sym_sqrt(m: torch.Tensor, inverse: bool = False) -> torch.Tensor:
    """Symmetric square root (or its inverse) of SPD matrices (..., d, d), by eigendecomposition; eigenvalues
    below 1e-12 of the largest are raised to it, so a flat direction gives a large, finite inverse."""
    lam, q = torch.linalg.eigh(m)
    lam = lam.clamp_min(1e-12 * lam.abs().amax(-1, keepdim=True).clamp_min(1e-300))
    r = lam.rsqrt() if inverse else lam.sqrt()
    return (q * r.unsqueeze(-2)) @ q.transpose(-1, -2)


def _mv(mat: torch.Tensor, vec: torch.Tensor) -> torch.Tensor:
    """Batched matrix-vector product mat @ vec over the leading dims."""
    return (mat @ vec.unsqueeze(-1)).squeeze(-1)


class _ManifoldNet(nn.Module):
    def __init__(self, manifold: Manifold, out_dim: int, cond_dim: int = 0, width: int = 32,
                 blocks: int = 2, activation: str = "celu", zero_init: bool = False,
                 input_gain: float = 1.0, runs: int = 1, standardise_state: bool = False,
                 affine_part: bool = False, reading=None):
        super().__init__()
        self.manifold = manifold
        self.cond_dim = int(cond_dim)
        # a conditional network may also read the innovation y - h(z) of its point (h: the model's
        # noiseless reading): near the posterior the map is close to linear in it, as the EnKF's is
        self.reading = reading if self.cond_dim else None
        self.standardises_state = bool(standardise_state)
        # a Gaussian OT map (affine in the manifold's chart at a base point) that a filter fits in
        # closed form at each update: phi and U each carry their part of it, and the networks, which
        # then read the whitened chart coordinates and start at 0, learn what it misses
        self.has_affine_part = bool(affine_part) and self.cond_dim > 0
        point_dim = manifold.tangent_dim if self.has_affine_part else manifold.embed_dim
        in_dim = point_dim + self.cond_dim * (2 if self.reading is not None else 1)
        self.body = ResidualMLP(in_dim, out_dim, width, blocks, activation,
                                zero_init or self.has_affine_part, input_gain, runs)
        if self.has_affine_part:
            d, k = manifold.tangent_dim, int(runs)
            eye = torch.eye(d).expand(k, d, d)
            self.register_buffer("aff_base", manifold.origin().expand(k, *manifold.point_shape).clone())
            for name in ("aff_a", "aff_a_inv", "aff_sqrt", "aff_isqrt"):
                self.register_buffer(name, eye.clone())
            self.register_buffer("aff_b", torch.zeros(k, d, self.cond_dim))
            self.register_buffer("aff_ybar", torch.zeros(k, self.cond_dim))
            self.register_buffer("aff_c", torch.zeros(k, d))
            self.register_buffer("aff_mean", torch.zeros(k, d))
            self.register_buffer("aff_scale", torch.ones(k))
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

    @torch.no_grad()
    def set_affine_part(self, base, a, b, ybar, c, mean, cov) -> None:
        """The Gaussian map v -> A v + B (y - y_bar) + c in the chart at ``base``, v = chart_log_base(z),
        of particles whose chart coordinates have ``mean`` and ``cov``: base (runs, *point), A and cov
        (runs, d, d) symmetric positive definite, B (runs, d, m), y_bar (runs, m), c and mean (runs, d)."""
        for buf, v in ((self.aff_base, base), (self.aff_a, a), (self.aff_b, b), (self.aff_ybar, ybar),
                       (self.aff_c, c), (self.aff_mean, mean)):
            buf.copy_(v.reshape(buf.shape).to(buf))
        self.aff_a_inv.copy_(torch.linalg.inv(self.aff_a.double()).to(self.aff_a_inv))
        cov = cov.reshape(self.aff_sqrt.shape).double()
        self.aff_sqrt.copy_(sym_sqrt(cov).to(self.aff_sqrt))
        self.aff_isqrt.copy_(sym_sqrt(cov, inverse=True).to(self.aff_isqrt))
        self.aff_scale.copy_((cov.diagonal(dim1=-2, dim2=-1).mean(-1)).to(self.aff_scale))  # the mean eigenvalue

    @torch.no_grad()
    def drop_correction(self, runs: torch.Tensor, generator: torch.Generator | None = None) -> None:
        """Re-initialise the network of the stacked runs selected by the bool mask ``runs``, its output
        layer zero: their network adds nothing, and those runs' map is the Gaussian part alone."""
        # the whole network, not only its output layer: a warm start from the hidden layers of a lost
        # max-min game trained corrections far worse than the Gaussian map (docs/guide.md, gaussian_part)
        self.body.reset_runs(runs, generator)

    def chart_terms(self, z: torch.Tensor, y: torch.Tensor) -> dict[str, torch.Tensor]:
        """The Gaussian part at points z and observations y, broadcast to z's leading dims: the base,
        v = chart_log_base(z), the whitened coordinates, A, A^-1, cov^1/2, s = B (y - y_bar) + c and the
        potential's scale (the mean eigenvalue of cov)."""
        m = self.manifold
        lead = z.shape[:z.dim() - len(m.point_shape)]
        vecs = {"base": self.aff_base, "ybar": self.aff_ybar, "c": self.aff_c, "mean": self.aff_mean,
                "scale": self.aff_scale}
        mats = {"a": self.aff_a, "a_inv": self.aff_a_inv, "sqrt": self.aff_sqrt, "isqrt": self.aff_isqrt,
                "b": self.aff_b}
        if len(lead) == 2:
            t = {k: v[:, None] for k, v in {**vecs, **mats}.items()}
        else:
            t = {k: v[0] for k, v in {**vecs, **mats}.items()}
        t["base"] = t["base"].expand_as(z)
        v = m.chart_log(t["base"], z)
        dy = y.reshape(*lead, self.cond_dim).to(v) - t["ybar"]
        t["v"] = v
        t["white"] = _mv(t["isqrt"], v - t["mean"])
        t["s"] = _mv(t["b"], dy) + t["c"]
        return t

    def output_scale(self, spread: torch.Tensor) -> torch.Tensor:
        """(runs, out_dim) output factors from the particles' tangent spread (runs, tangent_dim)."""
        raise NotImplementedError

    def scaled(self, out: torch.Tensor) -> torch.Tensor:
        """The body's output times out_scale (when the state is standardised)."""
        if not self.standardises_state:
            return out
        scale = self.out_scale if out.dim() == 2 else self.out_scale[:, None]
        return out * scale

    def features(self, z: torch.Tensor, y: torch.Tensor | None, point: torch.Tensor | None = None) -> torch.Tensor:
        """[embed(z), (y - shift) / scale] with leading dims (B,) or (runs, B); ``point`` replaces the
        (standardised) embedding (the whitened chart coordinates of the Gaussian part)."""
        if point is not None:
            x = point
        else:
            x = self.manifold.embed(z)
        if point is None and self.standardises_state:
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
            y = y.reshape(*lead, self.cond_dim).to(x)
            parts = [x, (y - shift) / scale]
            if self.reading is not None:
                parts.append((y - self.reading(z).reshape(*lead, self.cond_dim).to(x)) / scale)
            x = torch.cat(parts, dim=-1)
        return x


class Potential(_ManifoldNet):
    """Scalar potential phi(z[, y]), optionally plus a fixed part (:meth:`set_fixed_part`)."""

    def __init__(self, manifold: Manifold, cond_dim: int = 0, **kw):
        super().__init__(manifold, 1, cond_dim, **kw)
        #: a module z -> (...,) added to the network (otm.transport.entropic's c-transform), or None
        self.fixed_part: nn.Module | None = None
        #: False: phi is the fixed part alone, its network zero and not trained (the trainer skips phi-steps)
        self.trains_network = True
        #: True while the trainer's phi-step runs: the fixed part has no parameters, so the step's gradient
        #: does not need it, and leaving it out spares its (points x atoms) work
        self.network_only = False

    def set_fixed_part(self, part: nn.Module, train_network: bool = True) -> None:
        """phi = part + network from now on (an unconditional potential only). The network's output layer
        is zeroed, so phi starts at the part; with ``train_network`` the trainer then trains the network on
        what the part misses, without it phi stays the part."""
        if self.cond_dim or self.has_affine_part:
            raise ValueError("a fixed part needs an unconditional potential without a Gaussian part")
        self.fixed_part = part
        self.trains_network = bool(train_network)
        with torch.no_grad():
            self.body.weights[-1].zero_()
            self.body.biases[-1].zero_()

    def output_scale(self, spread):
        # grad phi is a displacement: phi scales with the square of the spread
        return spread.square().mean(-1, keepdim=True)

    def forward(self, z, y=None):
        if not self.has_affine_part:
            out = self.scaled(self.body(self.features(z, y))).squeeze(-1)
            return out if self.fixed_part is None or self.network_only else out + self.fixed_part(z)
        t = self.chart_terms(z, y)
        v, av = t["v"], _mv(t["a_inv"], t["v"])
        # the Gaussian map's potential on the target side: its stationarity condition
        # v - grad phi = A^-1 (v - s) inverts v -> A v + s
        gaussian = 0.5 * (v * (v - av)).sum(-1) + (av * t["s"]).sum(-1)
        return gaussian + t["scale"] * self.body(self.features(z, y, t["white"])).squeeze(-1)


class VectorField(_ManifoldNet):
    """Tangent field U(z[, y]) in Lie-algebra coordinates (R^tangent_dim).

    With ``affine_part`` (conditional fields only) the map is z -> chart_exp_base(A v + B (y - y_bar) + c
    + cov^1/2 net(cov^-1/2 (v - mean), y)), v = chart_log_base(z): the Gaussian OT map that
    :meth:`set_affine_part` fits (a filter's, at each update) and the network's correction to it.
    """

    def __init__(self, manifold: Manifold, cond_dim: int = 0, **kw):
        super().__init__(manifold, manifold.tangent_dim, cond_dim, **kw)

    def output_scale(self, spread):
        return spread

    def forward(self, z, y=None):
        if not self.has_affine_part:
            return self.scaled(self.body(self.features(z, y)))
        return self._affine_field(z, y, correction=True)

    def gaussian_field(self, z, y):
        """U of the Gaussian part alone (the network's correction left out)."""
        return self._affine_field(z, y, correction=False)

    def _affine_field(self, z, y, correction: bool):
        t = self.chart_terms(z, y)
        # the Gaussian map plus the network's correction, in whitened units, in the chart
        w = _mv(t["a"], t["v"]) + t["s"]
        if correction:
            w = w + _mv(t["sqrt"], self.body(self.features(z, y, t["white"])))
        # the U that moves z exactly to chart_exp(base, w)
        return -self.manifold.log(z, self.manifold.chart_exp(t["base"], w))
