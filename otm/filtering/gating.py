"""A robust gate for readings with outliers (spurious returns, occlusions), for the OT filter's Gaussian part
and the gated EnKF (``enkf_gated``).

The Gaussian map (``filter.gaussian_part``, and the ``gaussian`` filter) moves every particle by a gain times
the innovation y - y_bar. One spurious return far from every simulated reading then moves the whole
ensemble by a gain that was fitted for ordinary readings. The gate bounds that (a Huber-type robust
Kalman update). Per run, each reading component's simulated values get a median and a scale (1.4826 x
their median absolute deviation, which the outliers among them do not inflate);

* the measurement's innovation is clipped, component by component, at ``threshold`` scales from the
  median, so a spurious return moves the particles by at most the gain times that;
* the moments that set the gain are those of the simulated pairs whose components all lie within
  ``threshold`` scales (the pairs with a spurious reading are trimmed from them), and, with
  :meth:`ReadingGate.refine`, within ``threshold`` robust std of a linear regression of the readings on
  the states fitted on those pairs (a spurious reading that fell inside the gate lies off it).

A measurement component is clipped rather than left out: a filter that has lost track sees every reading
far from its simulated ones, and leaving them out would keep it lost (on `se2_landmarks` it did), while a
clipped innovation still pulls it back a step each update.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

#: the median absolute deviation times this is the standard deviation of a normal sample
MAD_TO_STD = 1.4826
#: a run with fewer pairs inside the gate than this plus the reading's dimension fits on all its pairs
MIN_INSIDE = 10


@dataclass
class ReadingGate:
    """Per run: the simulated readings' medians and robust std (K, m), the pairs inside the gate (K, N),
    and the gate's half-width in robust std."""

    centre: torch.Tensor
    scale: torch.Tensor
    inside: torch.Tensor
    threshold: float

    @classmethod
    def fit(cls, y_sim: torch.Tensor, threshold: float) -> "ReadingGate":
        """The gate of simulated readings y_sim (K, N, m)."""
        ys = y_sim.double()
        centre = ys.median(1).values                                              # (K, m)
        scale = MAD_TO_STD * (ys - centre[:, None]).abs().median(1).values
        # a component whose simulations hardly vary (a saturated reading): its spread over all of them
        scale = torch.where(scale > 0, scale, ys.std(1)).clamp_min(1e-12)
        inside = ((ys - centre[:, None]).abs() <= threshold * scale[:, None]).all(-1)
        return cls(centre=centre, scale=scale, inside=_enough(inside, ys.shape[-1]), threshold=float(threshold))

    def refine(self, v: torch.Tensor, y_sim: torch.Tensor) -> "ReadingGate":
        """The gate with its pairs trimmed again: the readings y_sim (K, N, m) regressed linearly on the
        states' coordinates v (K, N, d) over the pairs inside, and a pair kept inside only while each
        component's residual lies within ``threshold`` robust std (over those pairs) of the fit."""
        fit = linear_fit(v, y_sim, self.inside.to(v.device))
        res = (y_sim.double() - fit).abs()
        inside = self.inside.to(v.device)
        scale = MAD_TO_STD * torch.where(inside[..., None], res, torch.nan).nanmedian(1).values
        inside = inside & (res <= self.threshold * scale.clamp_min(1e-12)[:, None]).all(-1)
        return ReadingGate(centre=self.centre, scale=self.scale, inside=_enough(inside, y_sim.shape[-1]).to(
            self.inside.device), threshold=self.threshold)

    def clip(self, y: torch.Tensor) -> torch.Tensor:
        """Readings (K, m), or (K, N, m), with each component clipped to within ``threshold`` robust std of
        its run's median."""
        shape = (y.shape[0],) + (1,) * (y.dim() - 2) + (y.shape[-1],)
        centre, half = self.centre.to(y).reshape(shape), (self.threshold * self.scale.to(y)).reshape(shape)
        return torch.minimum(torch.maximum(y, centre - half), centre + half)

    def clipped_share(self, y: torch.Tensor) -> float:
        """The share of the measurement's components (K, m) that :meth:`clip` moves."""
        return float(((y.double() - self.centre.to(y.device)).abs() > self.threshold * self.scale.to(y.device))
                     .double().mean())

    @property
    def weights(self) -> torch.Tensor:
        """The pairs' weights in the gain's moments (K, N): 1 inside the gate, 0 outside."""
        return self.inside.double()


def linear_fit(v: torch.Tensor, y_sim: torch.Tensor, inside: torch.Tensor) -> torch.Tensor:
    """The least-squares fit of the readings y_sim (K, N, m) on the states' coordinates v (K, N, d) over the
    pairs ``inside`` (K, N), evaluated at every pair's state (K, N, m)."""
    w = inside.double().unsqueeze(-1)
    vd, yd = v.double(), y_sim.double()
    sw = w.sum(1, keepdim=True)
    dv = vd - (w * vd).sum(1, keepdim=True) / sw
    ybar = (w * yd).sum(1, keepdim=True) / sw
    c_vv = (dv * w).transpose(1, 2) @ dv
    ridge = 1e-9 * c_vv.diagonal(dim1=-2, dim2=-1).mean(-1).clamp_min(1e-300)[:, None, None]
    coef = torch.linalg.solve(c_vv + ridge * torch.eye(v.shape[-1], dtype=torch.float64, device=v.device),
                              (dv * w).transpose(1, 2) @ (yd - ybar))            # (K, d, m)
    return ybar + dv @ coef


def _enough(inside: torch.Tensor, m: int) -> torch.Tensor:
    """``inside`` (K, N), where a run with too few pairs inside to fit the moments (a gate far too narrow)
    counts all its pairs."""
    return inside | (inside.sum(1, keepdim=True) < MIN_INSIDE + m)
