"""Residual multilayer perceptron: the middle layers of the paper's networks, for K runs at once.

The networks are tiny (width 32), so a training step costs far less arithmetic than it costs
kernel launches: the loop is bound by per-op overhead. K independent networks (the seeds of a
sweep, the simulations of a filter) are therefore stacked along a leading axis and evaluated
by batched matmuls (one baddbmm per layer, bias and input gain folded in), so K runs cost
about the launches of one.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

#: otm.settings.ACTIVATIONS names these
ACTIVATIONS = {
    "relu": F.relu,
    "tanh": torch.tanh,
    "softplus": F.softplus,
    "silu": F.silu,
    "celu": F.celu,
    "gelu": F.gelu,
    "elu": F.elu,
}


@torch.no_grad()
def _draw_layer(w: torch.Tensor, b: torch.Tensor, runs, generator: torch.Generator | None = None) -> None:
    """Draw the runs ``runs`` (an index or mask) of one stacked layer as :class:`torch.nn.Linear` does,
    uniform in +-1/sqrt(fan_in), on the CPU from ``generator`` (None: torch's global one)."""
    bound = 1.0 / math.sqrt(w.shape[1])
    for t in (w, b):
        fresh = torch.empty(t[runs].shape, dtype=t.dtype).uniform_(-bound, bound, generator=generator)
        t[runs] = fresh.to(t.device)


class ResidualMLP(nn.Module):
    """``runs`` independent MLPs in -> width -> residual blocks (x + W2 act(W1 x)) -> out.

    Input (runs, B, in) gives (runs, B, out); with runs == 1 an input (B, in) gives (B, out).
    Layer l has weight (runs, fan_in, fan_out) and bias (runs, 1, fan_out), initialised as
    :class:`torch.nn.Linear` is (uniform in +-1/sqrt(fan_in)).
    """

    def __init__(self, in_dim: int, out_dim: int, width: int = 32, blocks: int = 2,
                 activation: str = "celu", zero_init: bool = False, input_gain: float = 1.0,
                 runs: int = 1):
        super().__init__()
        if activation not in ACTIVATIONS:
            raise ValueError(f"network.activation={activation!r}: unknown, allowed: {', '.join(ACTIVATIONS)}")
        self.runs, self.blocks = int(runs), int(blocks)
        self.act = ACTIVATIONS[activation]
        # a gain on the input scales the first layer's initial weights and, under Adam, how far
        # they can move per step: sharp features of phi (steep maps) need large first-layer weights
        self.input_gain = float(input_gain)
        dims = [(in_dim, width)] + [(width, width)] * (2 * self.blocks) + [(width, out_dim)]
        self.weights = nn.ParameterList([nn.Parameter(torch.empty(self.runs, i, o)) for i, o in dims])
        self.biases = nn.ParameterList([nn.Parameter(torch.empty(self.runs, 1, o)) for _, o in dims])
        with torch.no_grad():
            for w, b in self.layers():
                _draw_layer(w, b, slice(None))
            if zero_init:
                # start from phi = 0, U = 0 (the identity map) instead of a random field the
                # max-min game must first unlearn
                self.weights[-1].zero_()
                self.biases[-1].zero_()

    @torch.no_grad()
    def reset_runs(self, runs: torch.Tensor, generator: torch.Generator | None = None) -> None:
        """Re-initialise the stacked runs selected by the bool mask ``runs`` as at construction, with the
        output layer zero (those runs' network then adds nothing); ``generator`` (CPU) draws the weights."""
        for w, b in self.layers()[:-1]:
            _draw_layer(w, b, runs, generator)
        self.weights[-1][runs] = 0.0
        self.biases[-1][runs] = 0.0

    def layers(self) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """(weight (runs, fan_in, fan_out), bias (runs, 1, fan_out)) of every layer, input to output."""
        return list(zip(self.weights, self.biases))

    @torch.no_grad()
    def load_linear(self, linears: list[nn.Linear], run: int = 0) -> None:
        """Copy the weights of nn.Linear layers (in order: input, block layers, output) into one run."""
        for (w, b), lin in zip(self.layers(), linears, strict=True):
            w[run].copy_(lin.weight.T)
            b[run, 0].copy_(lin.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        single = x.dim() == 2
        if single:
            if self.runs != 1:
                raise ValueError(f"input of shape {tuple(x.shape)} for {self.runs} stacked runs: "
                                 f"expected (runs, batch, features)")
            x = x.unsqueeze(0)
        (w, b), *hidden, (w_out, b_out) = self.layers()
        h = self.act(torch.baddbmm(b, x, w, alpha=self.input_gain))
        for i in range(self.blocks):
            (w1, b1), (w2, b2) = hidden[2 * i], hidden[2 * i + 1]
            h = h + torch.baddbmm(b2, self.act(torch.baddbmm(b1, h, w1)), w2)
        out = torch.baddbmm(b_out, self.act(h), w_out)
        return out.squeeze(0) if single else out
