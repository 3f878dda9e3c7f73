"""SE(2) with the paper's product metric: points (x, y, theta), R^2 x S1."""

from __future__ import annotations

import torch

from otm.manifolds.base import Manifold
from otm.manifolds.circle import TWO_PI, angle_diff, check_angles, wrap_angle


class SE2(Manifold):
    """exp_z(u) = (x + u_x, y + u_y, theta + u_theta mod 2pi); d^2 = dx^2 + dy^2 + d_S1^2."""

    name = "se2"
    point_shape = (3,)

    tangent_dim = 3
    embed_dim = 4

    def embed(self, z):
        th = z[..., 2]
        return torch.stack([z[..., 0], z[..., 1], torch.cos(th), torch.sin(th)], dim=-1)

    def exp(self, z, v):
        return torch.cat([z[..., :2] + v[..., :2], wrap_angle(z[..., 2:] + v[..., 2:])], dim=-1)

    def log(self, z, w):
        return torch.cat([w[..., :2] - z[..., :2], angle_diff(w[..., 2:], z[..., 2:])], dim=-1)

    def sq_dist(self, z, w):
        return (z[..., :2] - w[..., :2]).square().sum(-1) + angle_diff(z[..., 2], w[..., 2]).square()

    def metric_diag(self):
        return torch.ones(3)

    def origin(self):
        return torch.zeros(3)

    def random_uniform(self, n, generator=None, low=-1.0, high=1.0):
        xy = low + (high - low) * torch.rand(n, 2, generator=generator)
        th = TWO_PI * torch.rand(n, 1, generator=generator)
        return torch.cat([xy, th], dim=-1)

    def mean(self, x, iters=20, tol=1e-7):
        """Mean position and circular mean heading (the product metric's Frechet mean, near the data)."""
        th = x[..., 2]
        head = torch.atan2(torch.sin(th).mean(-1), torch.cos(th).mean(-1)).unsqueeze(-1)
        return self.wrap(torch.cat([x[..., :2].mean(-2), head], dim=-1))

    def wrap(self, z):
        return torch.cat([z[..., :2], wrap_angle(z[..., 2:])], dim=-1)

    def validate_points(self, z, atol=1e-4):
        return super().validate_points(z, atol) or check_angles(z[:, 2:], atol, "headings")
