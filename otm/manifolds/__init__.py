"""Manifolds: the geometry (exp, log, distance, embedding, uniform samples) lives here, once."""

from otm.manifolds.base import Manifold
from otm.manifolds.circle import Circle
from otm.manifolds.euclidean import Euclidean
from otm.manifolds.se2 import SE2
from otm.manifolds.so3 import SO3
from otm.manifolds.torus import Torus

#: config name -> class; a new manifold is one file here plus conf/manifold/<name>.yaml
REGISTRY: dict[str, type[Manifold]] = {
    "s1": Circle,
    "se2": SE2,
    "so3": SO3,
    "euclidean": Euclidean,
    "torus": Torus,
}


def build_manifold(name: str, **params) -> Manifold:
    """Instantiate a manifold by its config name."""
    if name not in REGISTRY:
        raise ValueError(f"manifold.name={name!r}: unknown, allowed: {', '.join(REGISTRY)}")
    return REGISTRY[name](**params)


__all__ = ["Manifold", "Circle", "Euclidean", "SE2", "SO3", "Torus", "REGISTRY", "build_manifold"]
