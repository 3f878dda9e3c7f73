"""Sampling distributions on any manifold, built only from its exp, origin and uniform samples."""

from __future__ import annotations

import math

import torch

from otm.manifolds import Manifold


class Distribution:
    """A distribution on a manifold that can draw samples."""

    def __init__(self, manifold: Manifold):
        self.manifold = manifold

    def sample(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        raise NotImplementedError

    def split(self, share: float, generator: torch.Generator | None = None) -> tuple["Distribution", "Distribution"]:
        """(what training draws from, what held-out work draws from): the same law for a distribution
        whose every draw is fresh; a finite set of points sets ``share`` of them aside."""
        return self, self

    #: whether the two parts of :meth:`split` hold different points (else held-out draws are fresh draws)
    finite = False


def _broadcast(value, dim: int, what: str) -> torch.Tensor:
    t = torch.as_tensor(value, dtype=torch.get_default_dtype()).flatten()
    if t.numel() == 1:
        return t.expand(dim).clone()
    if t.numel() != dim:
        raise ValueError(f"{what}: expected {'1 number' if dim == 1 else f'1 or {dim} numbers'} for this "
                         f"manifold, got {t.numel()}")
    return t


class Uniform(Distribution):
    """Uniform (Haar) measure; Euclidean factors uniform on [low, high]."""

    def __init__(self, manifold: Manifold, low: float = -1.0, high: float = 1.0):
        super().__init__(manifold)
        self.low, self.high = float(low), float(high)

    def sample(self, n, generator=None):
        return self.manifold.random_uniform(n, generator, self.low, self.high)


class Gaussian(Distribution):
    """exp_mean(scale * eps), eps ~ N(0, I) in tangent coordinates (wrapped Gaussian on S1)."""

    def __init__(self, manifold: Manifold, mean=0.0, scale=1.0):
        super().__init__(manifold)
        self.mean = manifold.point(_broadcast(mean, manifold.tangent_dim, "mean"))
        self.scale = _broadcast(scale, manifold.tangent_dim, "scale")

    def sample(self, n, generator=None):
        eps = torch.randn(n, self.manifold.tangent_dim, generator=generator)
        base = self.mean.expand(n, *self.mean.shape)
        return self.manifold.exp(base, self.scale * eps)


class GeodesicLoop(Distribution):
    """exp_base(u * direction) with u ~ Uniform[0, period): uniform on a closed geodesic.

    The paper's SO(3) families are of this form (a coset of a one-parameter subgroup).
    """

    def __init__(self, manifold: Manifold, base=0.0, direction=1.0, period: float = 2 * math.pi):
        super().__init__(manifold)
        self.base = manifold.point(_broadcast(base, manifold.tangent_dim, "base"))
        self.direction = _broadcast(direction, manifold.tangent_dim, "direction")
        self.period = float(period)

    def sample(self, n, generator=None):
        u = self.period * torch.rand(n, 1, generator=generator)
        base = self.base.expand(n, *self.base.shape)
        return self.manifold.exp(base, u * self.direction)


class Mixture(Distribution):
    """Finite mixture; the number drawn from each component is multinomial."""

    def __init__(self, manifold: Manifold, components: list[Distribution], weights: list[float]):
        super().__init__(manifold)
        self.components = components
        self.weights = torch.as_tensor(weights, dtype=torch.float64)

    def sample(self, n, generator=None):
        idx = torch.multinomial(self.weights, n, replacement=True, generator=generator)
        counts = torch.bincount(idx, minlength=len(self.components)).tolist()
        parts = [c.sample(k, generator) for c, k in zip(self.components, counts) if k > 0]
        out = torch.cat(parts)
        return out[torch.randperm(n, generator=generator)]
