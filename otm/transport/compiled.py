"""The trainer's U-step and phi-step as pure functions of the parameter tensors, for torch.compile.

For width-32 networks one training step costs tens of microseconds of arithmetic and far more
in per-op overhead: kernel launches, autograd's graph, Python between the ops. Written with
torch.func (``functional_call`` and ``grad_and_value``) and an in-place Adam, a whole step
(forward, gradient, update) is one graph, which inductor fuses into a few loops and, on the CPU,
calls through its C++ wrapper (no Python between the kernels). The objective is the one of
:mod:`otm.transport.objective`; the eager trainer computes the same numbers (tests/test_compiled.py).
"""

from __future__ import annotations

from typing import Callable

import torch
from torch.func import functional_call, grad_and_value

from otm.transport.objective import inner_objective, phi_loss, phi_step_terms


def adam_update(params, grads, exp_avg, exp_avg_sq, steps, lr: torch.Tensor, beta1: float, beta2: float,
                eps: float) -> None:
    """torch.optim.Adam's update (no weight decay, no amsgrad), in place; ``lr`` a 0-d tensor."""
    for p, g, m, v, s in zip(params, grads, exp_avg, exp_avg_sq, steps):
        s.add_(1)
        m.lerp_(g, 1.0 - beta1)
        v.mul_(beta2).addcmul_(g, g, value=1.0 - beta2)
        denom = v.sqrt() / (1.0 - beta2 ** s).sqrt() + eps
        p.sub_(lr / (1.0 - beta1 ** s) * m / denom)


def _net(module, params: dict) -> Callable:
    return lambda z, y=None: functional_call(module, params, (z, y))


def u_step(manifold, phi, field, phi_params: dict, u_params: dict, adam_state: tuple, q, q_cond,
           lr: torch.Tensor, betas: tuple[float, float], eps: float) -> torch.Tensor:
    """One Adam step of U on E_Q[c(exp(-U), z') - phi(exp(-U))] (summed over runs); returns it per run."""
    def loss(params):
        per_run = inner_objective(manifold, _net(phi, phi_params), _net(field, params), q, q_cond)
        return per_run.sum(), per_run

    grads, (_, per_run) = grad_and_value(loss, has_aux=True)(u_params)
    adam_update(list(u_params.values()), [grads[k] for k in u_params], *adam_state, lr, *betas, eps)
    return per_run


def phi_step(manifold, phi, field, phi_params: dict, u_params: dict, adam_state: tuple, p, p_cond, q, q_cond,
             lr: torch.Tensor, betas: tuple[float, float], eps: float) -> torch.Tensor:
    """One Adam step of phi, maximising J in phi with U fixed; returns J on the batch per run."""
    moved, cost = phi_step_terms(manifold, _net(field, u_params), q, q_cond)

    def loss(params):
        per_run = phi_loss(_net(phi, params), moved, p, p_cond, q_cond)
        return per_run.sum(), per_run

    grads, (_, per_run) = grad_and_value(loss, has_aux=True)(phi_params)
    adam_update(list(phi_params.values()), [grads[k] for k in phi_params], *adam_state, lr, *betas, eps)
    return cost - per_run


#: outer iterations from which ``compile: auto`` compiles: a first compile takes 20-30 s on 2 cores
#: (a few after, from inductor's disk cache), won back at 3-5x the eager speed from about this many
AUTO_FROM_ITERATIONS = 2000


def resolve_compile(setting: bool | str, iterations: int) -> bool:
    """The ``compile`` setting (true, false or "auto") for a run of ``iterations`` outer iterations."""
    if setting == "auto":
        return iterations >= AUTO_FROM_ITERATIONS
    return bool(setting)


_COMPILED: dict[str, tuple[Callable, Callable]] = {}


def compiled_steps(device_type: str) -> tuple[Callable, Callable]:
    """(u_step, phi_step) compiled for one device type, shared by every trainer of the process.

    Shapes are static (each batch shape compiles once); dynamo guards let trainers with other
    networks, manifolds or devices reuse or extend the cache. Past dynamo's recompile limit (8
    problem shapes in one process) the next one fails to compile, and its trainer trains eagerly
    with a warning (same numbers, eager speed). On the CPU inductor's C++ wrapper removes the
    Python between kernels, which is most of what is left at this size.
    """
    if device_type not in _COMPILED:
        options = {"cpp_wrapper": True} if device_type == "cpu" else None
        _COMPILED[device_type] = tuple(torch.compile(fn, fullgraph=True, dynamic=False, options=options)
                                       for fn in (u_step, phi_step))
    return _COMPILED[device_type]
