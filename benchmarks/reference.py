"""A plain eager PyTorch loop of the paper's recipe: the baseline otm's trainer is measured against.

Written the straightforward way (one nn.Linear per layer, torch.optim.Adam with its defaults,
a fresh batch and a backward per step, the loss read back every iteration), with the same
objective, networks and geometry as otm, so that the two compute the same numbers on the same
inputs (tests/test_fast_path.py checks the objective and the gradients).
"""

from __future__ import annotations

import torch
from torch import nn

from otm.networks.mlp import ACTIVATIONS


class Block(nn.Module):
    def __init__(self, width: int, act):
        super().__init__()
        self.lin1, self.lin2, self.act = nn.Linear(width, width), nn.Linear(width, width), act

    def forward(self, x):
        return x + self.lin2(self.act(self.lin1(x)))


class Net(nn.Module):
    """embed(z) [+ y] -> width -> residual blocks -> out, as in the paper."""

    def __init__(self, manifold, out_dim: int, cond_dim: int = 0, width: int = 32, blocks: int = 2,
                 activation: str = "celu", input_gain: float = 1.0):
        super().__init__()
        self.manifold, self.cond_dim, self.input_gain = manifold, cond_dim, input_gain
        self.act = ACTIVATIONS[activation]
        self.inp = nn.Linear(manifold.embed_dim + cond_dim, width)
        self.blocks = nn.ModuleList([Block(width, self.act) for _ in range(blocks)])
        self.out = nn.Linear(width, out_dim)

    def linears(self) -> list[nn.Linear]:
        """The layers in the order otm's flat network stores them."""
        return [self.inp, *[lin for b in self.blocks for lin in (b.lin1, b.lin2)], self.out]

    def forward(self, z, y=None):
        x = self.manifold.embed(z)
        if self.cond_dim:
            x = torch.cat([x, y], dim=-1)
        h = self.act(self.inp(self.input_gain * x))
        for b in self.blocks:
            h = b(h)
        return self.out(self.act(h))


def objective_terms(manifold, phi, field, p, q):
    """(J on the batches, U's loss E_Q[c - phi(moved)]), as eq. max-min-OT."""
    moved = manifold.exp(q, -field(q))
    inner = (0.5 * manifold.sq_dist(moved, q) - phi(moved).squeeze(-1)).mean()
    return phi(p).squeeze(-1).mean() + inner, inner


def train(manifold, p_data, q_data, iterations: int, batch_size: int = 64, inner_steps: int = 10,
          lr: float = 1e-3, width: int = 32, blocks: int = 2, input_gain: float = 1.0, seed: int = 0):
    """Train phi and U the plain way; returns (phi, U, list of J per iteration)."""
    torch.manual_seed(seed)
    phi = Net(manifold, 1, width=width, blocks=blocks, input_gain=input_gain)
    field = Net(manifold, manifold.tangent_dim, width=width, blocks=blocks, input_gain=input_gain)
    opt_phi = torch.optim.Adam(phi.parameters(), lr=lr)
    opt_u = torch.optim.Adam(field.parameters(), lr=lr)
    history = []
    for _ in range(iterations):
        for _ in range(inner_steps):
            q = q_data[torch.randint(len(q_data), (batch_size,))]
            moved = manifold.exp(q, -field(q))
            loss_u = (0.5 * manifold.sq_dist(moved, q) - phi(moved).squeeze(-1)).mean()
            opt_u.zero_grad()
            loss_u.backward()
            opt_u.step()
        p = p_data[torch.randint(len(p_data), (batch_size,))]
        q = q_data[torch.randint(len(q_data), (batch_size,))]
        moved = manifold.exp(q, -field(q)).detach()
        loss_phi = phi(moved).squeeze(-1).mean() - phi(p).squeeze(-1).mean()
        opt_phi.zero_grad()
        loss_phi.backward()
        opt_phi.step()
        cost = 0.5 * manifold.sq_dist(moved, q).mean()
        history.append((cost - loss_phi).item())
    return phi, field, history
