"""The trainer's U-step and phi-step: pure functions of the parameter tensors, run eagerly or compiled.

These are the only training steps: the trainer calls them as plain Python (eager) or through
torch.compile (the very same functions). For width-32 networks one training step costs tens of
microseconds of arithmetic and far more in per-op overhead: kernel launches, autograd's graph,
Python between the ops. Under torch.compile a whole step (forward, gradient, the in-place Adam
update; with the Lipschitz penalty a gradient of a gradient) is one graph, written with torch.func
(``functional_call`` and ``grad_and_value``), which inductor fuses into a few loops and, on the
CPU, calls through its C++ wrapper (no Python between the kernels). Eagerly the same loss is
differentiated through the modules by autograd (:func:`_grad_and_value`: the same derivatives,
bitwise, without torch.func's per-call wrapping, which tripled an eager step's cost). The terms
are those of :mod:`otm.transport.objective`; eager and compiled agree up to rounding
(tests/test_compiled.py).
"""

from __future__ import annotations

from typing import Callable

import torch
from torch.compiler import is_compiling
from torch.func import functional_call, grad_and_value

from otm.transport.objective import inner_objective, lipschitz_excess, phi_loss, phi_step_terms


def adam_update(params, grads, exp_avg, exp_avg_sq, steps, lr: torch.Tensor, beta1: float, beta2: float,
                eps: float) -> None:
    """torch.optim.Adam's update (no weight decay, no amsgrad), in place; ``lr`` a 0-d tensor.

    The trainer's one Adam, eager and compiled. ``steps``: one 0-d float32 counter per tensor (see
    :class:`~otm.transport.trainer.AdamState`), all equal (the tensors step together), so the bias
    corrections come from the first. Foreach ops (one call for all the tensors) halve the eager
    cost of a loop over the tensors and compile to the loop's numbers, bitwise; all but
    ``_foreach_addcmul_``, which inductor lowers with another rounding: that one stays a loop.
    """
    torch._foreach_add_(steps, 1)
    torch._foreach_lerp_(exp_avg, grads, 1.0 - beta1)
    torch._foreach_mul_(exp_avg_sq, beta2)
    for v, g in zip(exp_avg_sq, grads):
        v.addcmul_(g, g, value=1.0 - beta2)
    # the bias corrections in the parameters' precision (the counters are float32 whatever it is)
    s = steps[0].to(exp_avg[0].dtype)
    denom = torch._foreach_sqrt(exp_avg_sq)
    torch._foreach_div_(denom, (1.0 - beta2 ** s).sqrt())
    torch._foreach_add_(denom, eps)
    update = torch._foreach_mul(exp_avg, lr / (1.0 - beta1 ** s))
    torch._foreach_div_(update, denom)
    torch._foreach_sub_(params, update)


def _net(module, params: dict) -> Callable:
    """``module`` evaluated at the parameter tensors ``params`` (torch.func's functional_call)."""
    return lambda z, y=None: functional_call(module, params, (z, y))


def _fixed(module, params: dict) -> Callable:
    """The network a step holds fixed: under torch.compile at ``params`` (graph inputs); eagerly the
    module itself, whose parameters ``params`` alias (the same numbers, without functional_call's cost)."""
    return _net(module, params) if is_compiling() else module


def _grad_and_value(loss: Callable, module, params: dict) -> tuple[list[torch.Tensor], torch.Tensor]:
    """(gradients in the order of ``params``, aux) of ``loss(net) -> (scalar, aux)`` at the network
    ``net`` = ``module`` with the parameters ``params`` (which alias the module's own).

    Under torch.compile: torch.func (functional_call + grad_and_value), the parameters inputs of
    one graph with the update. Eagerly: the same ``loss`` of the module itself through autograd,
    the same derivatives (bitwise: the same backward formulas) without torch.func's per-call
    wrapping, which made an eager outer iteration ~3x slower at the paper's sizes.
    """
    if is_compiling():
        grads, (_, aux) = grad_and_value(lambda prm: loss(_net(module, prm)), has_aux=True)(params)
        return [grads[k] for k in params], aux
    with torch.enable_grad():
        total, aux = loss(module)
        weights = [p for _, p in module.named_parameters()]
        grads = torch.autograd.grad(total, weights, materialize_grads=True)
    return list(grads), aux.detach()


def u_step(manifold, phi, field, phi_params: dict, u_params: dict, adam_state: tuple, q, q_cond,
           lr: torch.Tensor, betas: tuple[float, float], eps: float) -> torch.Tensor:
    """One Adam step of U on E_Q[c(exp(-U), z') - phi(exp(-U))] (summed over runs); returns it per run."""
    phi_net = _fixed(phi, phi_params)

    def loss(field_net):
        per_run = inner_objective(manifold, phi_net, field_net, q, q_cond)
        return per_run.sum(), per_run

    grads, per_run = _grad_and_value(loss, field, u_params)
    adam_update(list(u_params.values()), grads, *adam_state, lr, *betas, eps)
    return per_run


def phi_step(manifold, phi, field, phi_params: dict, u_params: dict, adam_state: tuple, p, p_cond, q, q_cond,
             lr: torch.Tensor, betas: tuple[float, float], eps: float,
             lipschitz_penalty: float = 0.0) -> torch.Tensor:
    """One Adam step of phi, maximising J in phi with U fixed; returns J on the batch per run.

    ``lipschitz_penalty`` > 0 adds that weight times :func:`~otm.transport.objective.lipschitz_excess`
    to the loss (needs ``manifold.diameter``); the J returned is the objective without it.
    """
    moved, cost = phi_step_terms(manifold, _fixed(field, u_params), q, q_cond)

    def loss(phi_net):
        per_run = phi_loss(phi_net, moved, p, p_cond, q_cond)
        regularised = per_run
        if lipschitz_penalty:
            regularised = per_run + lipschitz_penalty * lipschitz_excess(manifold, phi_net, p, p_cond, moved, q_cond)
        return regularised.sum(), per_run

    grads, per_run = _grad_and_value(loss, phi, phi_params)
    adam_update(list(phi_params.values()), grads, *adam_state, lr, *betas, eps)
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
#: torch.compile's backend for the steps (tests may trace with a lighter one)
BACKEND = "inductor"


def compiled_steps(device_type: str) -> tuple[Callable, Callable]:
    """(u_step, phi_step) compiled for one device type, shared by every trainer of the process.

    Shapes are static (each batch shape compiles once); dynamo guards let trainers with other
    networks, manifolds or devices reuse or extend the cache. Past dynamo's recompile limit (8
    problem shapes in one process) the next one fails to compile, and its trainer trains eagerly
    with a warning (same numbers, eager speed). On the CPU inductor's C++ wrapper removes the
    Python between kernels, which is most of what is left at this size.
    """
    if device_type not in _COMPILED:
        options = {"cpp_wrapper": True} if device_type == "cpu" and BACKEND == "inductor" else None
        _COMPILED[device_type] = tuple(torch.compile(fn, fullgraph=True, dynamic=False, backend=BACKEND,
                                                     options=options) for fn in (u_step, phi_step))
    return _COMPILED[device_type]
