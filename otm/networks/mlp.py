"""Residual multilayer perceptron: the middle layers of the paper's networks."""

from __future__ import annotations

from torch import nn

ACTIVATIONS: dict[str, type[nn.Module]] = {
    "relu": nn.ReLU,
    "tanh": nn.Tanh,
    "softplus": nn.Softplus,
    "silu": nn.SiLU,
    "celu": nn.CELU,
    "gelu": nn.GELU,
    "elu": nn.ELU,
}


class ResidualBlock(nn.Module):
    """x + W2 act(W1 x), a fully connected residual block."""

    def __init__(self, width: int, activation: str):
        super().__init__()
        self.lin1 = nn.Linear(width, width)
        self.lin2 = nn.Linear(width, width)
        self.act = ACTIVATIONS[activation]()

    def forward(self, x):
        return x + self.lin2(self.act(self.lin1(x)))


class ResidualMLP(nn.Module):
    """in -> width -> residual blocks -> out."""

    def __init__(self, in_dim: int, out_dim: int, width: int = 32, blocks: int = 2,
                 activation: str = "celu", zero_init: bool = False, input_gain: float = 1.0):
        super().__init__()
        if activation not in ACTIVATIONS:
            raise ValueError(f"network.activation={activation!r}: unknown, allowed: {', '.join(ACTIVATIONS)}")
        self.inp = nn.Linear(in_dim, width)
        # a gain on the input scales the first layer's initial weights and, under Adam, how far
        # they can move per step: sharp features of phi (steep maps) need large first-layer weights
        self.input_gain = float(input_gain)
        self.act = ACTIVATIONS[activation]()
        self.blocks = nn.Sequential(*[ResidualBlock(width, activation) for _ in range(blocks)])
        self.out = nn.Linear(width, out_dim)
        if zero_init:
            # start from phi = 0, U = 0 (the identity map) instead of a random field the
            # max-min game must first unlearn
            nn.init.zeros_(self.out.weight)
            nn.init.zeros_(self.out.bias)

    def forward(self, x):
        return self.out(self.act(self.blocks(self.act(self.inp(self.input_gain * x)))))
