"""Neural networks: embedding input layer -> residual MLP -> potential or vector field."""

from otm.networks.build import build_networks
from otm.networks.fields import Potential, VectorField
from otm.networks.mlp import ACTIVATIONS, ResidualMLP

__all__ = ["Potential", "VectorField", "ResidualMLP", "ACTIVATIONS", "build_networks"]
