"""Python API: fit and apply transport maps on a manifold from samples, without Hydra.

    from otm import fit_transport, manifolds
    m = fit_transport(manifolds.SO3(), p_samples, q_samples, iterations=5000)
    m.forward(x); m.backward(y); m.trajectory(x, t)

    c = fit_conditional(manifolds.Circle(), x_samples, y_samples, iterations=3000)
    c.sample_posterior(x_prior, y_obs)

Points are in the manifold's own representation (S1: angles in [0, 2pi), shape (n,); SE(2):
(n, 3) rows x, y, theta; SO(3): (n, 3, 3) rotations). Inputs may be numpy arrays or torch
tensors; numpy input gives numpy output, a tensor gives a tensor on the input's device, in the
input's floating dtype (the networks compute in torch's default dtype, float32 unless set). The
defaults of every knob are otm's recipe, the same dataclasses `otm train` and `otm filter` start
from (:mod:`otm.settings`): fit_transport takes TrainConfig's optimizer and network defaults,
fit_conditional FilterConfig's.
"""

from __future__ import annotations

from dataclasses import asdict, fields, replace
from typing import Any

import numpy as np
import torch

from otm.filtering.conditional import ConditionalMap
from otm.manifolds import Manifold
from otm.settings import (ConfigError, FilterConfig, NetworkSettings, OptimizerSettings, RunSettings, TrainConfig,
                          require, resolve_device)
from otm.transport.compiled import resolve_compile
from otm.transport.pipeline import build_trainer
from otm.transport.maps import TransportMap
from otm.transport.trainer import TrainData

__all__ = ["fit_transport", "fit_conditional", "TransportFit", "ConditionalFit", "default_settings"]

#: keyword arguments that are network settings (the rest are optimizer settings)
_NETWORK_KEYS = {f.name for f in fields(NetworkSettings)}
_OPTIMIZER_KEYS = {f.name for f in fields(OptimizerSettings)} - {"name"}


def default_settings(conditional: bool = False) -> tuple[OptimizerSettings, NetworkSettings]:
    """(optimizer, network) defaults: `otm train`'s, or with ``conditional`` `otm filter`'s."""
    cfg = FilterConfig() if conditional else TrainConfig()
    return cfg.optimizer, cfg.network


def _settings(conditional: bool, n: int, options: dict[str, Any]) -> tuple[OptimizerSettings, NetworkSettings]:
    opt, net = default_settings(conditional)
    opt_kw, net_kw = {}, {}
    for key, value in options.items():
        if value is None:
            continue
        if key in _NETWORK_KEYS:
            net_kw[key] = value
        elif key in _OPTIMIZER_KEYS:
            opt_kw[key] = tuple(value) if key == "betas" else value
        else:
            allowed = ", ".join(sorted(_NETWORK_KEYS | _OPTIMIZER_KEYS | {"seed", "device", "threads", "progress"}))
            raise TypeError(f"unknown keyword argument {key!r}; allowed: {allowed}")
    settings, network = replace(opt, **opt_kw), replace(net, **net_kw)
    settings.check(prefix="")
    network.check(prefix="")
    if not conditional and "phi_batch_size" not in opt_kw:
        # the recipe's phi batch (1024) is for 10^5 samples; a smaller sample set caps it
        settings = replace(settings, phi_batch_size=min(settings.phi_batch_size, n))
    for key in ("batch_size", "phi_batch_size"):
        if getattr(settings, key) > n:
            raise ConfigError(f"{key}={getattr(settings, key)}: must be <= the number of samples ({n})")
    return settings, network


def _points(manifold: Manifold, x, what: str, device=None, min_points: int = 0) -> torch.Tensor:
    """x as a float tensor of valid points (numpy or torch input), at least ``min_points`` of them."""
    t = torch.as_tensor(np.asarray(x) if not isinstance(x, torch.Tensor) else x)
    t = t.to(torch.get_default_dtype())
    if tuple(t.shape) == tuple(manifold.point_shape):
        shape = ", ".join(["n", *map(str, manifold.point_shape)])
        raise ValueError(f"{what}: expected a batch of points of shape ({shape}), got one point; pass {what}[None]")
    if min_points and t.dim() and t.shape[0] < min_points:
        got = "no points" if t.shape[0] == 0 else f"{t.shape[0]} point(s)"
        raise ValueError(f"{what}: {got} (got shape {tuple(t.shape)}); need at least {min_points} points")
    reason = manifold.validate_points(t.detach().cpu())
    if reason is not None:
        raise ValueError(f"{what}: {reason}")
    return t.to(device) if device is not None else t


def _observations(y, n: int, what: str) -> torch.Tensor:
    t = torch.as_tensor(np.asarray(y) if not isinstance(y, torch.Tensor) else y).to(torch.get_default_dtype())
    if t.dim() not in (1, 2) or (t.dim() == 2 and t.shape[1] == 0):
        raise ValueError(f"{what}: expected shape ({n},) or ({n}, m), one observation of m numbers per point, "
                         f"got shape {tuple(t.shape)}")
    t = t[:, None] if t.dim() == 1 else t
    if t.shape[0] != n:
        raise ValueError(f"{what}: {t.shape[0]} observations for {n} points (one row per point)")
    if not torch.isfinite(t).all():
        raise ValueError(f"{what}: row {int(torch.nonzero(~torch.isfinite(t).all(-1))[0, 0]) + 1}: non-finite value")
    return t


def _like(out: torch.Tensor, x):
    """out in the type of the user's input x: numpy for numpy, else a tensor on x's device, in x's
    floating dtype (the networks compute in torch's default dtype, float32 unless set otherwise)."""
    if isinstance(x, torch.Tensor):
        return out.to(device=x.device, dtype=x.dtype if x.is_floating_point() else out.dtype)
    out = out.detach().cpu().numpy()
    dtype = np.asarray(x).dtype
    return out.astype(dtype) if np.issubdtype(dtype, np.floating) else out


def _manifold(manifold) -> Manifold:
    """The manifold argument, refused in one line unless it is a Manifold (an instance, not a name)."""
    if isinstance(manifold, Manifold):
        return manifold
    hint = (f"; build it, e.g. otm.manifolds.build_manifold({manifold!r}) or otm.manifolds.Circle()"
            if isinstance(manifold, str) else "")
    raise TypeError(f"manifold: expected an otm.manifolds.Manifold, got {type(manifold).__name__} "
                    f"{manifold!r}{hint}")


class _Fit:
    def __init__(self, manifold: Manifold, trainer, settings: OptimizerSettings, network: NetworkSettings):
        self.manifold, self.trainer = manifold, trainer
        self.device = trainer.device
        self.settings, self.network = settings, network
        phi, field = trainer.eval_networks
        self.phi, self.field = phi.eval(), field.eval()

    @property
    def history(self) -> dict[str, list]:
        """The objective J every ``log_every`` iterations: {"iteration": [...], "objective": [...]}."""
        return {"iteration": list(self.trainer.history.iterations), "objective": list(self.trainer.history.objective)}

    def config(self) -> dict:
        """The settings this map was trained with (optimizer and network)."""
        return {"optimizer": asdict(self.settings), "network": asdict(self.network)}


class TransportFit(_Fit):
    """A learned OT map: ``forward`` T(z) = exp_z(-grad phi(z)), ``backward`` T^-1(z') = exp_z'(-U(z')),
    ``trajectory`` the geodesics X(t) = exp_z(-t grad phi(z))."""

    def __init__(self, manifold, trainer, settings, network):
        super().__init__(manifold, trainer, settings, network)
        self.map = TransportMap(manifold, self.phi, self.field)

    def forward(self, x):
        """Source points pushed to the target: exp_x(-grad phi(x))."""
        return _like(self.map.forward(_points(self.manifold, x, "x", self.device)), x)

    def backward(self, y):
        """Target points pulled back to the source: exp_y(-U(y))."""
        return _like(self.map.backward(_points(self.manifold, y, "y", self.device)), y)

    def trajectory(self, x, t):
        """Points X(t) = exp_x(-t grad phi(x)) for times t (a number or shape (k,)): shape (k, *x.shape)."""
        tt = torch.as_tensor(np.asarray(t) if not isinstance(t, torch.Tensor) else t,
                             dtype=torch.get_default_dtype()).reshape(-1).to(self.device)
        if tt.numel() == 0 or not bool(torch.isfinite(tt).all()):
            raise ValueError(f"t: {tt.numel()} time(s), expected finite times (0: the source, 1: the target), "
                             f"got {tt.tolist()[:8]}")
        return _like(self.map.trajectory(_points(self.manifold, x, "x", self.device), tt), x)

    __call__ = forward


class ConditionalFit(_Fit):
    """A learned conditional map (block-triangular transport): for an observation y_obs it carries
    prior particles x to the posterior, x -> exp_x(-U(x, y_obs))."""

    def __init__(self, manifold, trainer, settings, network):
        super().__init__(manifold, trainer, settings, network)
        self.map = ConditionalMap(manifold, self.phi, self.field)
        self.obs_dim = self.field.cond_dim

    def _condition(self, y, n: int, what: str, dtype) -> torch.Tensor:
        """y as (1 or n, obs_dim) observations, refused with a message naming ``what`` otherwise."""
        yy = torch.as_tensor(np.asarray(y) if not isinstance(y, torch.Tensor) else y, dtype=dtype)
        m = self.obs_dim
        if yy.dim() > 2 or (yy.dim() == 2 and yy.shape[1] != m) or yy.numel() == 0 or yy.numel() % m:
            raise ValueError(f"{what}: {yy.numel()} number(s) of shape {tuple(yy.shape)}, but this map's "
                             f"observations have obs_dim={m}: give one observation ({m},) or one per point ({n}, {m})")
        yy = yy.reshape(-1, m)
        if yy.shape[0] not in (1, n):
            raise ValueError(f"{what}: {yy.shape[0]} observations for {n} points (give one, or one per point; "
                             f"obs_dim={m})")
        if not torch.isfinite(yy).all():
            raise ValueError(f"{what}: non-finite value in {yy.tolist() if yy.numel() <= 8 else 'the observations'}")
        return yy

    def _apply(self, x, y, what: str):
        z = _points(self.manifold, x, "x", self.device)
        yy = self._condition(y, z.shape[0], what, z.dtype)
        return _like(self.map.apply(z, yy.to(self.device)), x)

    def apply(self, x, y):
        """exp_x(-U(x, y)): ``y`` is one observation (m,), broadcast to every x, or one per point (n, m)."""
        return self._apply(x, y, "y")

    def sample_posterior(self, x_prior, y_obs):
        """Posterior particles for the observation y_obs (m,) from prior particles x_prior (n, ...)."""
        return self._apply(x_prior, y_obs, "y_obs")

    __call__ = apply


def _threads(threads: int | None) -> int:
    """torch CPU threads for training: None takes the run default (``threads``); 0 keeps torch's."""
    value = RunSettings().threads if threads is None else threads
    require(isinstance(value, int) and not isinstance(value, bool) and value >= 0, "threads", value,
            "must be an integer >= 0 (0: torch's default)")
    return value


def _compile(value: bool | str | None, iterations: int) -> bool:
    """torch.compile the training steps? None takes the run default (``compile``: auto)."""
    value = RunSettings().compile if value is None else value
    require(isinstance(value, bool) or value == "auto", "compile", value, "allowed: True, False, 'auto'")
    return resolve_compile(value, iterations)


def _fit(manifold: Manifold, data: TrainData, cond, settings, network, seed: int, device: str, progress: bool,
         threads: int, compile: bool):
    old = torch.get_num_threads()
    if threads:
        torch.set_num_threads(threads)
    try:
        dev = torch.device(device)
        data = TrainData(p=data.p.to(dev), q=data.q.to(dev),
                         p_cond=None if data.p_cond is None else data.p_cond.to(dev),
                         q_cond=None if data.q_cond is None else data.q_cond.to(dev))
        trainer = build_trainer(manifold, network, settings, seed, dev, cond=cond, compile=compile,
                                data=data if cond is None else None)
        trainer.fit(data, progress=progress)
    finally:
        torch.set_num_threads(old)
    return trainer


def fit_transport(manifold: Manifold, source, target, *, iterations: int | None = None,
                  batch_size: int | None = None, lr: float | None = None, width: int | None = None,
                  blocks: int | None = None, seed: int = 0, device: str = "cpu", threads: int | None = None,
                  compile: bool | None = None, progress: bool = True, **options) -> TransportFit:
    """Learn the OT map from the distribution of ``source`` samples (P) to that of ``target`` (Q).

    Solves the max-min problem (eq. max-min-OT) over a potential phi and a vector field U with
    otm's recipe; None keeps a knob's default. ``options``: any other field of
    :class:`otm.settings.OptimizerSettings` or :class:`otm.settings.NetworkSettings` (``phi_batch_size``, ``inner_steps``,
    ``lr_final``, ``schedule``, ``ema_decay``, ``activation``, ``input_gain``, ...). The phi batch
    defaults to min(1024, number of samples). ``device``: cpu, cuda or auto. ``threads``: torch CPU
    threads while training (None: the run default, 1; 0: leave torch's setting), restored afterwards.
    ``compile``: torch.compile the training steps, True, False or "auto" (None: the run default,
    auto: from 2000 iterations, where the 20-30 s first compile is won back).
    """
    manifold = _manifold(manifold)
    p = _points(manifold, source, "source", min_points=2)
    q = _points(manifold, target, "target", min_points=2)
    n = min(p.shape[0], q.shape[0])
    settings, network = _settings(False, n, dict(options, iterations=iterations, batch_size=batch_size,
                                                 lr=lr, width=width, blocks=blocks))
    trainer = _fit(manifold, TrainData(p=p, q=q), None, settings, network, int(seed), resolve_device(device),
                   progress, _threads(threads), _compile(compile, settings.iterations))
    return TransportFit(manifold, trainer, settings, network)


def fit_conditional(manifold: Manifold, x_samples, y_samples, *, iterations: int | None = None,
                    batch_size: int | None = None, lr: float | None = None, width: int | None = None,
                    blocks: int | None = None, seed: int = 0, device: str = "cpu", threads: int | None = None,
                    compile: bool | None = None, progress: bool = True, **options) -> ConditionalFit:
    """Learn the conditional map of the joint samples (x_i, y_i) ~ P_XY (x from the prior, y its
    observation): phi(x, y) trains on the pairs, U(x, y) on the independent coupling (y shuffled),
    as `otm filter` does (eq. max-min-OT-FPF). ``y_samples``: shape (n,) or (n, m).
    """
    manifold = _manifold(manifold)
    x = _points(manifold, x_samples, "x_samples", min_points=2)
    y = _observations(y_samples, x.shape[0], "y_samples")
    settings, network = _settings(True, x.shape[0], dict(options, iterations=iterations, batch_size=batch_size,
                                                         lr=lr, width=width, blocks=blocks))
    perm = torch.randperm(x.shape[0], generator=torch.Generator().manual_seed(int(seed)))
    data = TrainData(p=x, q=x, p_cond=y, q_cond=y[perm])
    trainer = _fit(manifold, data, y, settings, network, int(seed), resolve_device(device), progress,
                   _threads(threads), _compile(compile, settings.iterations))
    return ConditionalFit(manifold, trainer, settings, network)
