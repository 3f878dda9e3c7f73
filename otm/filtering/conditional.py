"""Training data and the learned map of the conditional problem (eq. max-min-OT-FPF).

phi's side P is the joint P_XY (pairs (x_i, y_i) with y_i = h(x_i) + W_i); U's side Q
is the independent coupling P_X x P_Y (x_i with a permuted y). The trainer's pull-back
exp_x(-U(x, y)) carries Q to P, so for a fixed observation y it carries the prior
P_X to the posterior P_X|Y(. | y).
"""

from __future__ import annotations

import torch

from otm.transport.trainer import TrainData


def joint_training_data(model, n: int, generator: torch.Generator | None = None,
                        independent_q: bool = False) -> TrainData:
    """TrainData(p=x, p_cond=y, q=x', q_cond=y[perm]) with x ~ prior, y = observe(x).

    x' = x (default) or an independent prior draw (``independent_q=True``); y[perm] uses
    a random permutation from ``generator``, which breaks the pairing.
    """
    x = model.sample_prior(n, generator)
    y = model.observe(x, generator)
    q = model.sample_prior(n, generator) if independent_q else x
    perm = torch.randperm(n, generator=generator)
    return TrainData(p=x, q=q, p_cond=y, q_cond=y[perm])


class ConditionalMap:
    """T(x, y) = exp_x(-U(x, y)) from a trained conditional field U (and optionally its phi)."""

    def __init__(self, manifold, field, phi=None):
        self.manifold, self.field, self.phi = manifold, field, phi

    @classmethod
    def from_trainer(cls, trainer) -> "ConditionalMap":
        """The map of a trained :class:`~otm.transport.trainer.Trainer` (its EMA networks when enabled)."""
        phi, field = trainer.eval_networks
        return cls(trainer.manifold, field, phi)

    @torch.no_grad()
    def apply(self, x: torch.Tensor, y_obs: torch.Tensor) -> torch.Tensor:
        """Posterior particles exp_x(-U(x, y_obs)) from prior particles x.

        x (n, *point) with y_obs (m,) or (n, m); or, for stacked networks, x (runs, n, *point)
        with y_obs (runs, m) (each run's observation) or (runs, n, m).
        """
        lead = x.shape[:x.dim() - self.manifold.origin().dim()]
        y = torch.as_tensor(y_obs, dtype=x.dtype if x.is_floating_point() else None, device=x.device)
        m = y.shape[-1] if y.dim() else 1
        if len(lead) == 1:
            y = y.reshape(-1, m).expand(lead[0], m)
        else:
            y = y.reshape(lead[0], -1, m).expand(*lead, m)
        return self.manifold.wrap(self.manifold.exp(x, -self.field(x, y)))

    __call__ = apply
