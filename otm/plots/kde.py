"""Kernel density estimation on the circle with a von Mises kernel."""

from __future__ import annotations

import math

import numpy as np
from scipy.special import i0e

TWO_PI = 2.0 * math.pi

#: cap on the spread used by the bandwidth rule: the std of a uniform angle on [-pi, pi)
_MAX_SIGMA = math.pi / math.sqrt(3.0)
#: concentration bounds of the rule of thumb (kappa = 1e4 is a bandwidth of 0.01 rad)
_KAPPA_MIN, _KAPPA_MAX = 1e-2, 1e4
#: elements of one (chunk, grid) block of kernel evaluations
_CHUNK_ELEMS = 1 << 21


def circular_std(samples: np.ndarray) -> float:
    """Circular standard deviation sqrt(-2 log R), R the mean resultant length."""
    a = np.asarray(samples, dtype=np.float64).ravel()
    r = math.hypot(np.cos(a).mean(), np.sin(a).mean())
    return math.sqrt(-2.0 * math.log(max(r, 1e-300)))


def rule_of_thumb_kappa(samples: np.ndarray) -> float:
    """Silverman's bandwidth h = 1.06 sigma n^(-1/5) on the circular std, kappa = 1 / h^2.

    sigma is capped at the std of a uniform angle, so near-uniform and multimodal
    samples (mean resultant length ~ 0) do not get an unbounded bandwidth.
    """
    a = np.asarray(samples, dtype=np.float64).ravel()
    n = max(a.size, 1)
    sigma = min(circular_std(a), _MAX_SIGMA)
    h = 1.06 * sigma * n ** (-0.2)
    if h <= 0.0:
        return _KAPPA_MAX
    return float(np.clip(1.0 / (h * h), _KAPPA_MIN, _KAPPA_MAX))


def von_mises_kde(samples: np.ndarray, grid: np.ndarray, kappa: float | None = None) -> np.ndarray:
    """Density of the angles ``samples`` at angles ``grid`` (any real values, taken mod 2pi).

    f(x) = mean_i exp(kappa cos(x - s_i)) / (2 pi I0(kappa)), which is periodic and
    integrates to 1 over one period. Evaluated as exp(kappa (cos - 1)) / (2 pi i0e(kappa))
    so large kappa does not overflow; samples are processed in chunks to bound memory.
    ``kappa`` defaults to :func:`rule_of_thumb_kappa`.
    """
    s = np.asarray(samples, dtype=np.float64).ravel()
    g = np.asarray(grid, dtype=np.float64)
    out_shape = g.shape
    g = g.ravel()
    if s.size == 0:
        raise ValueError("von_mises_kde: no samples")
    s = s[np.isfinite(s)]
    if s.size == 0:
        raise ValueError("von_mises_kde: no finite samples")
    k = rule_of_thumb_kappa(s) if kappa is None else float(kappa)
    if not k > 0.0:
        raise ValueError(f"von_mises_kde: kappa must be > 0, got {kappa}")
    # cos(x - s) = cos x cos s + sin x sin s: one matrix product per chunk
    cg, sg = np.cos(g), np.sin(g)
    total = np.zeros_like(g)
    step = max(1, _CHUNK_ELEMS // max(g.size, 1))
    for start in range(0, s.size, step):
        c = s[start:start + step]
        cos_d = np.outer(np.cos(c), cg) + np.outer(np.sin(c), sg)
        total += np.exp(k * (cos_d - 1.0)).sum(axis=0)
    dens = total / (s.size * TWO_PI * i0e(k))
    return dens.reshape(out_shape)
