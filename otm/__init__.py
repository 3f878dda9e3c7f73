"""otm: optimal transport maps and nonlinear filters on Riemannian manifolds."""

__version__ = "0.1.0"
