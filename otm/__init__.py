"""otm: optimal transport maps and nonlinear filters on Riemannian manifolds.

    from otm import fit_transport, manifolds
    m = fit_transport(manifolds.SO3(), p_samples, q_samples, iterations=5000)

The names below are loaded on first use, so `otm --help` does not import torch.
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

#: name -> module that defines it (see otm/api.py)
_API = {"fit_transport": "otm.api", "fit_conditional": "otm.api", "TransportFit": "otm.api",
        "ConditionalFit": "otm.api", "manifolds": None}

__all__ = ["__version__", *_API]


def __getattr__(name: str):
    if name not in _API:
        raise AttributeError(f"module 'otm' has no attribute {name!r}")
    if _API[name] is None:
        return importlib.import_module(f"otm.{name}")
    return getattr(importlib.import_module(_API[name]), name)


def __dir__() -> list[str]:
    return sorted({*globals(), *_API})
