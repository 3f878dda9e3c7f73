"""Alternating Adam optimisation of the max-min objective, with checkpoints and resume."""

from __future__ import annotations

import copy
import logging
import math
import time
from dataclasses import dataclass, field as dc_field
from pathlib import Path
from typing import Callable

import torch
from tqdm.auto import tqdm

from otm import stopping
from otm.errors import NumericalFault
from otm.manifolds import Manifold
from otm.settings import OptimizerSettings
from otm.transport.checkpoint import save_checkpoint
from otm.transport.compiled import compiled_steps, phi_step, u_step
from otm.transport.objective import lipschitz_excess

log = logging.getLogger(__name__)


class _Average:
    """Running average of a module's parameters (an evaluation copy).

    ``decay > 0``: exponential moving average; ``decay == 0``: uniform average of every
    update since the first (Polyak-Ruppert tail averaging when updates start late).
    """

    def __init__(self, module: torch.nn.Module, decay: float):
        self.decay = decay
        self.count = 0
        self.module = copy.deepcopy(module).requires_grad_(False)

    @torch.no_grad()
    def update(self, module: torch.nn.Module) -> None:
        self.count += 1
        weight = 1.0 / self.count if self.decay == 0 else 1.0 - self.decay
        torch._foreach_lerp_(list(self.module.parameters()), list(module.parameters()), weight)


class AdamState:
    """Adam's state over a fixed list of parameters: exp_avg, exp_avg_sq, steps, betas and eps.

    The update is :func:`otm.transport.compiled.adam_update` (in the training steps, eager or
    compiled); this holds its tensors and their checkpoint layout {"exp_avg", "exp_avg_sq", "steps"}.
    """

    def __init__(self, params, betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8):
        params = list(params)
        self.beta1, self.beta2 = (float(b) for b in betas)
        self.eps = float(eps)
        self.exp_avg = [torch.zeros_like(p) for p in params]
        self.exp_avg_sq = [torch.zeros_like(p) for p in params]
        # float32 whatever the default dtype: dynamo takes a 0-d float64 tensor for a Python scalar
        # and drops the compiled step's in-place increment (every bias correction then divides by 0)
        self.steps = [torch.zeros((), dtype=torch.float32, device=p.device) for p in params]

    def tensors(self) -> tuple[list[torch.Tensor], list[torch.Tensor], list[torch.Tensor]]:
        """(exp_avg, exp_avg_sq, steps): the state argument of the training steps."""
        return self.exp_avg, self.exp_avg_sq, self.steps

    def state_dict(self) -> dict:
        return {"exp_avg": self.exp_avg, "exp_avg_sq": self.exp_avg_sq, "steps": self.steps}

    @torch.no_grad()
    def load_state_dict(self, state: dict) -> None:
        for key in ("exp_avg", "exp_avg_sq", "steps"):
            for mine, saved in zip(getattr(self, key), state[key], strict=True):
                mine.copy_(saved)


@dataclass
class TrainData:
    """Training samples of the two sides: P (phi's side) and Q (U's side), with optional observations.

    Points (N, *point_shape) and observations (N, m) for one run, or with a leading runs axis,
    (runs, N, ...), for stacked networks (each run trains on its own samples).
    """

    p: torch.Tensor
    q: torch.Tensor
    p_cond: torch.Tensor | None = None
    q_cond: torch.Tensor | None = None

    def stacked(self, point_ndim: int, runs: int) -> "TrainData":
        """The same data with the runs axis made explicit (added when the data has none)."""
        def lead(x, ndim):
            if x is None:
                return None
            if x.dim() == ndim + 1:
                x = x.unsqueeze(0)
            if x.dim() != ndim + 2 or x.shape[0] != runs:
                raise ValueError(f"training data of shape {tuple(x.shape)} for {runs} run(s): expected "
                                 f"(N, ...) or ({runs}, N, ...) with {ndim} point dimension(s)")
            return x
        return TrainData(lead(self.p, point_ndim), lead(self.q, point_ndim), lead(self.p_cond, 1),
                         lead(self.q_cond, 1))


@dataclass
class History:
    iterations: list[int] = dc_field(default_factory=list)
    objective: list[float] = dc_field(default_factory=list)


class Trainer:
    """Solves max_phi min_U J(phi, U) by alternating Adam steps (inner_steps U-steps per phi-step).

    phi and U may stack ``runs`` independent networks (see :class:`~otm.networks.mlp.ResidualMLP`):
    the loss is the sum of the runs' losses, so each run's gradient is its own, and Adam, being
    elementwise, updates each run exactly as if it trained alone.

    One implementation of a step, :func:`otm.transport.compiled.u_step` and ``phi_step``
    (torch.func, in-place Adam), called eagerly or, with ``compile``, through torch.compile: the
    same numbers up to rounding, the Lipschitz penalty included. The J returned, logged and kept
    in the history is the objective, without the penalty.
    """

    def __init__(self, manifold: Manifold, phi: torch.nn.Module, field: torch.nn.Module,
                 settings: OptimizerSettings, seed: int = 0, device: str | torch.device = "cpu",
                 compile: bool = False):
        self.manifold, self.phi, self.field, self.s = manifold, phi, field, settings
        self.device = torch.device(device)
        self.runs = int(getattr(phi, "runs", 1))
        self._rows = torch.arange(self.runs, device=self.device)[:, None]
        self._point_ndim = manifold.origin().dim()
        self.opt_phi = AdamState(phi.parameters(), settings.betas)
        self.opt_field = AdamState(field.parameters(), settings.betas)
        averaging = settings.ema_decay > 0 or settings.average_from < 1.0
        self.ema = [_Average(phi, settings.ema_decay), _Average(field, settings.ema_decay)] if averaging else None
        self._average_start = (int(settings.average_from * settings.iterations)
                               if settings.ema_decay == 0 else 0)
        self.generator = torch.Generator(device=self.device).manual_seed(int(seed))
        self.iteration = 0
        self.history = History()
        #: J summed over the iterations since the last record, and their count (kept in checkpoints,
        #: so a resumed run records the same history as an uninterrupted one)
        self._acc = torch.zeros(self.runs, device=self.device)
        self._n_acc = 0
        #: seconds spent in fit() over every session of this run (resumes included)
        self.train_seconds = 0.0
        #: best (phi, U) by the held-out score, when selection is enabled
        self.best: dict | None = None
        #: entries written into every checkpoint that a resume must match (set by the caller: config, shapes)
        self.meta: dict = {}
        #: the caller's own state, written into every checkpoint and restored with it
        self.extra: dict = {}
        # the penalty needs a bounded manifold (the diameter); 0 leaves it out of the phi-step's graph
        self._penalty = float(settings.lipschitz_penalty) if settings.lipschitz_penalty and manifold.diameter else 0.0
        # detached aliases of the parameters: the steps update them in place, so the modules, the
        # averages and the checkpoints see every step
        self._phi_params = {k: v.detach() for k, v in phi.named_parameters()}
        self._u_params = {k: v.detach() for k, v in field.named_parameters()}
        self._lr = torch.zeros((), device=self.device)
        #: phi's fixed part (otm.transport.entropic), whose values on the source samples are cached per data set
        self._fixed = getattr(phi, "fixed_part", None)
        self._fixed_p: tuple[int, torch.Tensor] | None = None
        self._steps: tuple[Callable, Callable] = (u_step, phi_step)
        self._compiled = False
        #: steps (0: U, 1: phi) whose first compiled call is still to come (a failure there: eager)
        self._untried: set[int] = set()
        if compile:
            log.info("training steps through torch.compile (the first step compiles; inductor caches on disk)")
            self._steps, self._compiled, self._untried = compiled_steps(self.device.type), True, {0, 1}

    @property
    def compiled(self) -> bool:
        """Whether the steps run through torch.compile (False after a failed compile)."""
        return self._compiled

    @property
    def lr(self) -> float:
        """The learning rate of the current outer iteration (the schedule at ``self.iteration``)."""
        return self.s.lr * self.s.lr_factor(self.iteration)

    # ---- evaluation networks --------------------------------------------------------

    @property
    def eval_networks(self) -> tuple[torch.nn.Module, torch.nn.Module]:
        """(phi, U) used for the maps: the weight averages when enabled and started."""
        if self.ema is not None and self.ema[0].count > 0:
            return self.ema[0].module, self.ema[1].module
        return self.phi, self.field

    def selected_networks(self) -> tuple[torch.nn.Module, torch.nn.Module]:
        """The best-scoring (phi, U) when selection ran, else :attr:`eval_networks`."""
        phi, field = self.eval_networks
        if self.best is None:
            return phi, field
        phi, field = copy.deepcopy(phi), copy.deepcopy(field)
        phi.load_state_dict(self.best["phi"])
        field.load_state_dict(self.best["field"])
        return phi, field

    def _select(self, score_fn: Callable[[torch.nn.Module, torch.nn.Module], float]) -> None:
        phi, field = self.eval_networks
        score = float(score_fn(phi, field))
        if self.best is None or score < self.best["score"]:
            self.best = {"score": score, "iteration": self.iteration,
                         "phi": copy.deepcopy(phi.state_dict()), "field": copy.deepcopy(field.state_dict())}
        log.debug("held-out score %.3f at iteration %d (best %.3f at %d)", score, self.iteration,
                  self.best["score"], self.best["iteration"])

    # ---- state ----------------------------------------------------------------------

    def state_dict(self) -> dict:
        return {
            "iteration": self.iteration,
            "phi": self.phi.state_dict(),
            "field": self.field.state_dict(),
            "opt_phi": self.opt_phi.state_dict(),
            "opt_field": self.opt_field.state_dict(),
            "ema": [e.module.state_dict() for e in self.ema] if self.ema else None,
            "ema_count": self.ema[0].count if self.ema else 0,
            "generator": self.generator.get_state(),
            "best": self.best,
            "history": {"iterations": self.history.iterations, "objective": self.history.objective},
            "objective_sum": self._acc, "objective_count": self._n_acc, "train_seconds": self.train_seconds,
        }

    def load_state_dict(self, state: dict) -> None:
        self.iteration = int(state["iteration"])
        self.phi.load_state_dict(state["phi"])
        self.field.load_state_dict(state["field"])
        self.opt_phi.load_state_dict(state["opt_phi"])
        self.opt_field.load_state_dict(state["opt_field"])
        if self.ema and state.get("ema"):
            for e, sd in zip(self.ema, state["ema"]):
                e.module.load_state_dict(sd)
                e.count = int(state.get("ema_count", 0))
        # generator states are CPU byte tensors whatever the device; one written on another device
        # type (CUDA's Philox vs the CPU's Mersenne Twister) does not fit: sampling restarts from the seed
        gen = state["generator"].cpu()
        if gen.numel() == self.generator.get_state().numel():
            self.generator.set_state(gen)
        else:
            log.warning("checkpoint written on another device type: batch sampling restarts from the seed on %s",
                        self.device)
        self.history = History(list(state["history"]["iterations"]), list(state["history"]["objective"]))
        self.best = state.get("best")
        if "objective_sum" in state:  # a checkpoint without the running sums starts them afresh
            self._acc = state["objective_sum"].to(self.device)
            self._n_acc = int(state["objective_count"])
        self.train_seconds = float(state.get("train_seconds", 0.0))

    # ---- training -------------------------------------------------------------------

    def _batch(self, x: torch.Tensor, cond: torch.Tensor | None, idx: torch.Tensor):
        """Rows idx (runs, B) of each run's samples x (runs, N, ...)."""
        return x[self._rows, idx], (cond[self._rows, idx] if cond is not None else None)

    def _indices(self, n: int, *shape: int) -> torch.Tensor:
        """Uniform sample indices of shape (*shape[:-1], runs, shape[-1]) into N = n samples."""
        return torch.randint(n, (*shape[:-1], self.runs, shape[-1]), generator=self.generator, device=self.device)

    def step(self, data: TrainData) -> torch.Tensor:
        """One outer iteration: inner_steps U-steps, then one phi-step. Returns J on the phi batch (per run)."""
        s = self.s
        data = data.stacked(self._point_ndim, self.runs)
        self._lr.fill_(self.lr)
        n_q = data.q.shape[1]
        inner_idx = self._indices(n_q, s.inner_steps, s.batch_size)  # one draw for all U-steps
        u_state = self.opt_field.tensors()
        # eagerly the U-steps differentiate through the module phi: its weights need no gradient
        # (compiled, the steps read the detached aliases; the flags change nothing)
        self.phi.requires_grad_(False)
        for i in range(s.inner_steps):
            inner = self._call(0, u_state, *self._batch(data.q, data.q_cond, inner_idx[i]))
        self.phi.requires_grad_(True)
        # phi sees one batch per outer iteration against U's inner_steps: a larger phi batch
        # lowers the noise of the potential (hence of T = exp(-grad phi)) at little cost
        b = s.phi_batch_size or s.batch_size
        p_idx = self._indices(data.p.shape[1], b)
        if self._fixed is None:
            p, pc = self._batch(data.p, data.p_cond, p_idx)
            q, qc = self._batch(data.q, data.q_cond, self._indices(n_q, b))
            value = self._call(1, self.opt_phi.tensors(), p, pc, q, qc)
        else:
            value = self._step_with_fixed_part(data, p_idx, n_q, b, inner)
        if self.ema is not None and self.iteration >= self._average_start:
            self.ema[0].update(self.phi)
            self.ema[1].update(self.field)
        return value.detach()

    def _step_with_fixed_part(self, data: TrainData, p_idx: torch.Tensor, n_q: int, b: int,
                              inner: torch.Tensor) -> torch.Tensor:
        """The phi-step of a potential with a fixed part: the network alone is stepped (the part has no
        parameters), or none is where phi is the part alone. Returns J estimated as E_P[phi] on the phi
        batch (the part's values cached on the source samples) plus the last U-step's E_Q[c - phi(exp(-U))]."""
        if self._fixed_p is None or self._fixed_p[0] != data.p.data_ptr():
            with torch.no_grad():
                values = torch.cat([self._fixed(chunk) for chunk in torch.split(data.p, 4096, dim=1)], dim=1)
            self._fixed_p = (data.p.data_ptr(), values)
        p, pc = self._batch(data.p, data.p_cond, p_idx)
        fixed_p = self._fixed_p[1][self._rows, p_idx].mean(-1)
        if not self.phi.trains_network:
            return fixed_p + inner
        q, qc = self._batch(data.q, data.q_cond, self._indices(n_q, b))
        self.phi.network_only = True
        try:
            self._call(1, self.opt_phi.tensors(), p, pc, q, qc)
        finally:
            self.phi.network_only = False
        with torch.no_grad():
            network_p = self.phi.scaled(self.phi.body(self.phi.features(p, pc))).squeeze(-1).mean(-1)
        return network_p + fixed_p + inner

    def _call(self, which: int, adam_state: tuple, *batch) -> torch.Tensor:
        """Run step ``which`` (0: U, 1: phi) on one batch; a compiled step failing its first call
        (the compile) leaves the trainer eager, with a warning, and the step runs eagerly."""
        opt = self.opt_field if which == 0 else self.opt_phi
        args = (self.manifold, self.phi, self.field, self._phi_params, self._u_params, adam_state, *batch,
                self._lr, (opt.beta1, opt.beta2), opt.eps) + ((self._penalty,) if which == 1 else ())
        if which not in self._untried:
            return self._steps[which](*args)
        try:
            out = self._steps[which](*args)
        except Exception as e:  # noqa: BLE001 - a compiler missing or failing must not stop training
            log.warning("torch.compile failed (%s: %s); training eagerly (compile=false hides this)",
                        type(e).__name__, str(e).splitlines()[0] if str(e) else "")
            self._steps, self._compiled, self._untried = (u_step, phi_step), False, set()
            return self._steps[which](*args)
        self._untried.discard(which)
        return out

    def lipschitz_excess(self, p, pc, moved, qc) -> torch.Tensor:
        """The phi-step's regulariser on these batches (:func:`otm.transport.objective.lipschitz_excess`)."""
        return lipschitz_excess(self.manifold, self.phi, p, pc, moved, qc)

    def fit(self, data: TrainData, checkpoint_path: Path | None = None, checkpoint_every: int = 0,
            progress: bool = True, on_checkpoint: Callable[[], None] | None = None,
            until: int | None = None,
            score_fn: Callable[[torch.nn.Module, torch.nn.Module], float] | None = None,
            score_every: int = 0, score_from: float = 0.5,
            monitor: Callable[["Trainer"], None] | None = None, monitor_every: int = 0) -> History:
        """Train up to ``until`` (default ``settings.iterations``) outer iterations from ``self.iteration``.

        With ``score_every`` > 0 and a ``score_fn(phi, U) -> float`` (lower is better, on held-out
        samples), the networks are scored every ``score_every`` iterations from the fraction
        ``score_from`` of the run on, and the best-scoring ones are kept (:meth:`selected_networks`).
        ``monitor(trainer)`` runs every ``monitor_every`` iterations and at the end (tracking only).

        SIGINT/SIGTERM (:mod:`otm.stopping`) finish the current iteration, write the checkpoint and
        raise :class:`otm.stopping.Interrupted`; a non-finite objective raises :class:`NumericalFault`
        without overwriting the last good checkpoint.
        """
        with stopping.stop_on_signals():
            return self._fit(data, checkpoint_path, checkpoint_every, progress, on_checkpoint, until, score_fn,
                             score_every, score_from, monitor, monitor_every)

    def _fit(self, data, checkpoint_path, checkpoint_every, progress, on_checkpoint, until, score_fn, score_every,
             score_from, monitor, monitor_every) -> History:
        s = self.s
        acc = self._acc
        t0 = time.perf_counter()
        start_seconds = self.train_seconds
        stop = s.iterations if until is None else min(int(until), s.iterations)
        bar = tqdm(total=stop, initial=self.iteration, disable=not progress,
                   desc="train", unit="it", dynamic_ncols=True, mininterval=0.5)
        if self._untried:
            bar.set_postfix_str("compiling the steps")
        try:
            while self.iteration < stop:
                acc += self.step(data)
                self._n_acc += 1
                self.iteration += 1
                self.train_seconds = start_seconds + time.perf_counter() - t0
                bar.update(1)
                last = self.iteration == stop
                if self.iteration % s.log_every == 0 or last:
                    value = float(acc.mean()) / self._n_acc  # the only host sync of the loop (mean over runs)
                    acc.zero_()
                    self._n_acc = 0
                    if not math.isfinite(value) or not self._params_finite():
                        raise NumericalFault(self.iteration)
                    self.history.iterations.append(self.iteration)
                    self.history.objective.append(value)
                    bar.set_postfix(J=f"{value:.4f}", lr=f"{self.lr:.1e}")
                if (score_fn is not None and score_every and self.iteration % score_every == 0
                        and self.iteration >= score_from * s.iterations):
                    self._select(score_fn)
                if monitor is not None and (last or (monitor_every and self.iteration % monitor_every == 0)):
                    monitor(self)
                if checkpoint_path is not None and (
                        last or (checkpoint_every and self.iteration % checkpoint_every == 0)):
                    if self._n_acc == 0 or self._params_finite():
                        save_checkpoint(checkpoint_path, self.checkpoint_payload())
                        if on_checkpoint:
                            on_checkpoint()
                signum = stopping.requested()
                if signum is not None:
                    saved = checkpoint_path is not None and self._params_finite()
                    if saved:
                        save_checkpoint(checkpoint_path, self.checkpoint_payload())
                    raise stopping.Interrupted(signum, "iteration", self.iteration, saved=saved)
        finally:
            bar.close()
        log.info("trained to iteration %d in %.1f s", self.iteration, time.perf_counter() - t0)
        return self.history

    def _params_finite(self) -> bool:
        return all(torch.isfinite(p).all() for p in (*self.phi.parameters(), *self.field.parameters()))

    def checkpoint_payload(self) -> dict:
        return {"meta": dict(self.meta), "trainer": self.state_dict(), "extra": dict(self.extra)}
