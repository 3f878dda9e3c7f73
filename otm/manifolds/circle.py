"""The circle S1 = SO(2), points as angles in [0, 2pi)."""

from __future__ import annotations

import math

import numpy as np
import torch

from otm.manifolds.base import Manifold

TWO_PI = 2.0 * math.pi


def wrap_angle(a: torch.Tensor) -> torch.Tensor:
    """Angles into [0, 2pi)."""
    return torch.remainder(a, TWO_PI)


def angle_diff(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Signed shortest difference a - b in [-pi, pi)."""
    return torch.remainder(a - b + math.pi, TWO_PI) - math.pi


class Circle(Manifold):
    """S1 with exp_theta(u) = theta + u mod 2pi and d = min(|dtheta|, 2pi - |dtheta|)."""

    name = "s1"
    point_shape = ()
    renderer = "circle"

    @property
    def tangent_dim(self) -> int:
        return 1

    @property
    def embed_dim(self) -> int:
        return 2

    def embed(self, z):
        return torch.stack([torch.cos(z), torch.sin(z)], dim=-1)

    def exp(self, z, v):
        return wrap_angle(z + v[..., 0])

    def log(self, z, w):
        return angle_diff(w, z).unsqueeze(-1)

    def sq_dist(self, z, w):
        return angle_diff(z, w).square()

    def metric_diag(self):
        return torch.ones(1)

    def origin(self):
        return torch.zeros(())

    def random_uniform(self, n, generator=None, low=-1.0, high=1.0):
        return TWO_PI * torch.rand(n, generator=generator)

    def wrap(self, z):
        return wrap_angle(z)

    def validate_points(self, z, atol=1e-4):
        reason = super().validate_points(z, atol)
        if reason is None and ((z < -atol) | (z > TWO_PI + atol)).any():
            return "angles outside [0, 2pi)"
        return reason

    def exact_transport(self, source, target):
        from otm.exact_ot import circle_ot

        cost, map_fn = circle_ot(source.detach().cpu().double().numpy(),
                                 target.detach().cpu().double().numpy())

        def apply(z: torch.Tensor) -> torch.Tensor:
            out = map_fn(z.detach().cpu().double().numpy())
            return torch.as_tensor(np.asarray(out), dtype=z.dtype, device=z.device)

        return cost, apply
