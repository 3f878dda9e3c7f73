"""Validation of composed configs: a bad value fails at start-up naming key, value and what is allowed."""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

from omegaconf import DictConfig, OmegaConf

from otm.manifolds import REGISTRY as MANIFOLDS
from otm.networks import ACTIVATIONS
from otm.transport.trainer import OptimizerSettings

log = logging.getLogger(__name__)


class ConfigError(ValueError):
    """A user error in the config: one line naming the key, the value and what is allowed."""


def require(ok: bool, key: str, value: Any, allowed: str) -> None:
    """Raise ConfigError('key=value: allowed') unless ok."""
    if not ok:
        raise ConfigError(f"{key}={value!r}: {allowed}")


def _int(cfg: Mapping, key: str, prefix: str, minimum: int | None = None) -> int:
    v = cfg.get(key)
    require(isinstance(v, int) and not isinstance(v, bool), f"{prefix}{key}", v, "must be an integer")
    if minimum is not None:
        require(v >= minimum, f"{prefix}{key}", v, f"must be >= {minimum}")
    return v


def _float(cfg: Mapping, key: str, prefix: str, positive: bool = False) -> float:
    v = cfg.get(key)
    require(isinstance(v, (int, float)) and not isinstance(v, bool), f"{prefix}{key}", v, "must be a number")
    require(math.isfinite(v), f"{prefix}{key}", v, "must be finite")
    if positive:
        require(v > 0, f"{prefix}{key}", v, "must be > 0")
    return float(v)


@dataclass
class NetworkSettings:
    width: int = 32
    blocks: int = 2
    activation: str = "celu"
    zero_init: bool = False
    input_gain: float = 1.0

    def body_kwargs(self) -> dict:
        """Keyword arguments of the residual body shared by phi and U."""
        return dict(width=self.width, blocks=self.blocks, activation=self.activation,
                    zero_init=self.zero_init, input_gain=self.input_gain)


@dataclass
class EvalSettings:
    n: int = 2000
    n_exact: int = 2000
    n_reference: int = 1_000_000
    repeats: int = 5
    trajectory_steps: int = 21


def to_container(cfg) -> dict:
    if isinstance(cfg, DictConfig):
        return OmegaConf.to_container(cfg, resolve=True)
    return dict(cfg)


def parse_optimizer(cfg: Mapping, prefix: str = "optimizer.") -> OptimizerSettings:
    """Typed optimizer settings from the optimizer group."""
    known = {f.name for f in fields(OptimizerSettings)}
    for k in cfg:
        require(k in known, f"{prefix}{k}", cfg[k], f"unknown key, allowed: {', '.join(sorted(known))}")
    require(cfg.get("name", "adam") == "adam", f"{prefix}name", cfg.get("name"), "allowed: adam")
    lr = _float(cfg, "lr", prefix, positive=True)
    lr_final = _float(cfg, "lr_final", prefix, positive=True)
    sched = cfg.get("schedule")
    require(sched in ("constant", "cosine", "exponential"), f"{prefix}schedule", sched,
            "allowed: constant, cosine, exponential")
    betas = cfg.get("betas")
    require(isinstance(betas, (list, tuple)) and len(betas) == 2 and all(0 <= b < 1 for b in betas),
            f"{prefix}betas", betas, "two numbers in [0, 1)")
    ema = _float(cfg, "ema_decay", prefix)
    require(0 <= ema < 1, f"{prefix}ema_decay", ema, "must be in [0, 1) (0 disables averaging)")
    sel_from = _float(cfg, "select_from", prefix)
    require(0 <= sel_from <= 1, f"{prefix}select_from", sel_from, "must be in [0, 1]")
    avg = _float(cfg, "average_from", prefix)
    require(0 <= avg <= 1, f"{prefix}average_from", avg, "must be in [0, 1] (1 disables tail averaging)")
    lip = _float(cfg, "lipschitz_penalty", prefix) if "lipschitz_penalty" in cfg else 0.0
    require(lip >= 0, f"{prefix}lipschitz_penalty", lip, "must be >= 0 (0 disables)")
    return OptimizerSettings(
        name="adam", lr=lr, lr_final=lr_final, schedule=sched, betas=tuple(betas),
        batch_size=_int(cfg, "batch_size", prefix, 1), phi_batch_size=_int(cfg, "phi_batch_size", prefix, 0),
        inner_steps=_int(cfg, "inner_steps", prefix, 1),
        lipschitz_penalty=lip,
        iterations=_int(cfg, "iterations", prefix, 1), ema_decay=ema, average_from=avg,
        select_every=_int(cfg, "select_every", prefix, 0), select_from=sel_from,
        log_every=_int(cfg, "log_every", prefix, 1))


def parse_network(cfg: Mapping, prefix: str = "network.") -> NetworkSettings:
    act = cfg.get("activation")
    require(act in ACTIVATIONS, f"{prefix}activation", act, f"allowed: {', '.join(ACTIVATIONS)}")
    zero = cfg.get("zero_init", False)
    require(isinstance(zero, bool), f"{prefix}zero_init", zero, "must be true or false")
    return NetworkSettings(width=_int(cfg, "width", prefix, 1), blocks=_int(cfg, "blocks", prefix, 0),
                           activation=act, zero_init=zero,
                           input_gain=_float(cfg, "input_gain", prefix, positive=True) if "input_gain" in cfg else 1.0)


def parse_eval(cfg: Mapping, prefix: str = "eval.") -> EvalSettings:
    return EvalSettings(n=_int(cfg, "n", prefix, 2), n_exact=_int(cfg, "n_exact", prefix, 2),
                        n_reference=_int(cfg, "n_reference", prefix, 2),
                        repeats=_int(cfg, "repeats", prefix, 1),
                        trajectory_steps=_int(cfg, "trajectory_steps", prefix, 2))


def parse_manifold(cfg: Mapping) -> tuple[str, dict]:
    name = cfg.get("name")
    require(name in MANIFOLDS, "manifold.name", name, f"allowed: {', '.join(MANIFOLDS)}")
    params = {k: v for k, v in cfg.items() if k != "name"}
    for k, v in params.items():
        _int(params, k, "manifold.", 1)
    return name, params


def parse_device(value: Any) -> str:
    """``device``: cpu, cuda (refused where torch sees no GPU) or auto (cuda when available, else cpu)."""
    require(value in ("auto", "cpu", "cuda"), "device", value, "allowed: auto, cpu, cuda")
    import torch

    if value == "auto":
        picked = "cuda" if torch.cuda.is_available() else "cpu"
        log.info("device=auto: using %s (torch.cuda.is_available() is %s)", picked, picked == "cuda")
        return picked
    if value == "cuda" and not torch.cuda.is_available():
        raise ConfigError("device=cuda: torch.cuda.is_available() is False on this machine "
                          f"(torch {torch.__version__}); use device=cpu or device=auto")
    return value


def parse_title(c: Mapping) -> str | None:
    """The figure title (``title``; null: each plot's default)."""
    t = c.get("title")
    require(t is None or isinstance(t, str), "title", t, "must be null or a string")
    return t


def parse_compile(c: Mapping) -> bool | str:
    """The top-level ``compile`` setting: torch.compile the training steps (true, false or auto)."""
    v = c.get("compile", False)
    require(isinstance(v, bool) or v == "auto", "compile", v,
            "allowed: true, false, auto (compile runs of 2000 outer iterations or more)")
    return v


def parse_run(c: Mapping) -> tuple[int, str, str, dict]:
    """The keys every command shares: (seed, device, manifold name, manifold parameters)."""
    seed = _int(c, "seed", "")
    device = parse_device(c.get("device"))
    name, params = parse_manifold(c["manifold"])
    return seed, device, name, params
