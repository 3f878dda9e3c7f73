"""`otm train`: build the problem from a config, train, checkpoint, evaluate, write outputs."""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path

import numpy as np
import torch

from otm import metrics
from otm.config import (ConfigError, NetworkSettings, parse_compile, parse_eval, parse_network, parse_run,
                        parse_title, parse_optimizer, require, to_container, _int)
from otm.distributions import DistributionConfigError, build_distribution
from otm.manifolds import build_manifold
from otm.networks import Potential, VectorField
from otm.transport.checkpoint import CheckpointError, load_checkpoint
from otm.transport.compiled import resolve_compile
from otm.transport.evaluate import evaluate_transport
from otm.transport.maps import TransportMap
from otm.transport.trainer import OptimizerSettings, Trainer, TrainData

log = logging.getLogger(__name__)

CHECKPOINT = "checkpoint.pt"


def build_trainer(manifold, net: NetworkSettings, opt: OptimizerSettings, seed: int, device,
                  cond: torch.Tensor | None = None, compile: bool = False) -> Trainer:
    """Seeded phi and U (``torch.manual_seed(seed)``) on ``device`` and their :class:`Trainer`.

    ``cond`` (n, m): training observations of a conditional map; the networks then read y in R^m,
    standardised by these observations' mean and std (set before the trainer copies them for averaging).
    ``compile``: the trainer's steps run through torch.compile. Shared by `otm train` and :mod:`otm.api`.
    """
    torch.manual_seed(seed)
    kw = net.body_kwargs()
    cond_dim = 0 if cond is None else int(cond.shape[-1])
    phi = Potential(manifold, cond_dim=cond_dim, **kw).to(device)
    field = VectorField(manifold, cond_dim=cond_dim, **kw).to(device)
    if cond is not None:
        for module in (phi, field):
            module.standardise_condition(cond.to(device))
    return Trainer(manifold, phi, field, opt, seed=seed, device=device, compile=compile)


class TransportExperiment:
    """Everything `otm train` builds from one validated config."""

    def __init__(self, cfg):
        c = to_container(cfg)
        self.cfg = c
        self.seed, device, name, params = parse_run(c)
        self.device = torch.device(device)
        self.manifold = build_manifold(name, **params)
        d = c["distribution"]
        require(d.get("manifold") == name, "distribution.manifold", d.get("manifold"),
                f"this distribution is for another manifold; pick one for manifold={name}")
        try:
            self.source = build_distribution(self.manifold, d["source"], "distribution.source")
            self.target = build_distribution(self.manifold, d["target"], "distribution.target")
        except DistributionConfigError as e:
            raise ConfigError(str(e)) from e
        self.net = parse_network(c["network"])
        self.opt = parse_optimizer(c["optimizer"])
        self.eval = parse_eval(c["eval"])
        self.n_train = _int(c["data"], "n_train", "data.", 1)
        for key in ("batch_size", "phi_batch_size"):
            require(getattr(self.opt, key) <= self.n_train, f"optimizer.{key}", getattr(self.opt, key),
                    f"must be <= data.n_train={self.n_train}")
        self.checkpoint_every = _int(c, "checkpoint_every", "", 0)
        self.threads = _int(c, "threads", "", 0)
        self.compile = resolve_compile(parse_compile(c), self.opt.iterations)

    def build(self):
        """Seeded networks, trainer and training data."""
        if self.threads:
            torch.set_num_threads(self.threads)
        trainer = build_trainer(self.manifold, self.net, self.opt, self.seed, self.device,
                                compile=self.compile)
        trainer.meta = {"manifold": self.manifold.name, "network": dict(self.cfg["network"]),
                        "embed_dim": self.manifold.embed_dim, "tangent_dim": self.manifold.tangent_dim}
        g = torch.Generator().manual_seed(self.seed)
        data = TrainData(p=self.source.sample(self.n_train, g).to(self.device),
                         q=self.target.sample(self.n_train, g).to(self.device))
        return trainer, data


def held_out_score(exp: TransportExperiment):
    """score(phi, U) = ED(T(P'), Q') / floor + ED(T^-1(Q'), P') / floor on fixed held-out samples.

    The held-out sets come from their own seed, independent of training and final evaluation.
    """
    g = torch.Generator().manual_seed(exp.seed + 2)
    n, m, dev = exp.eval.n, exp.manifold, exp.device
    p_val, q_val = exp.source.sample(n, g).to(dev), exp.target.sample(n, g).to(dev)
    floor_q = metrics.noise_floor(m, lambda k: exp.target.sample(k, g).to(dev), n, exp.eval.repeats)
    floor_p = metrics.noise_floor(m, lambda k: exp.source.sample(k, g).to(dev), n, exp.eval.repeats)

    def score(phi, field) -> float:
        tmap = TransportMap(m, phi, field)
        return (metrics.energy_distance(m, tmap.forward(p_val), q_val) / floor_q
                + metrics.energy_distance(m, tmap.backward(q_val), p_val) / floor_p)

    return score


def check_compatible(meta: dict, expected: dict, path: Path) -> None:
    """Refuse a checkpoint made for another manifold or network shape."""
    for k, v in expected.items():
        if meta.get(k) != v:
            raise CheckpointError(f"{path}: made for {k}={meta.get(k)!r}, this run has {k}={v!r}")


def run_training(cfg, out_dir: Path) -> dict:
    """Train (or resume) in ``out_dir`` and write checkpoint.pt, samples.npz, metrics.json, plots."""
    exp = TransportExperiment(cfg)
    out_dir = Path(out_dir)
    trainer, data = exp.build()
    ckpt = out_dir / CHECKPOINT
    if exp.cfg.get("resume"):
        state = load_checkpoint(ckpt, map_location=exp.device)
        check_compatible(state.get("meta", {}), trainer.meta, ckpt)
        trainer.load_state_dict(state["trainer"])
        log.info("resumed from %s at iteration %d", ckpt, trainer.iteration)
    log.info("training %s -> %s on %s, %d iterations", exp.cfg["distribution"]["source"].get("kind"),
             exp.cfg["distribution"]["target"].get("kind"), exp.manifold, exp.opt.iterations)
    t0 = time.perf_counter()
    score_fn = held_out_score(exp) if exp.opt.select_every else None
    trainer.fit(data, checkpoint_path=ckpt, checkpoint_every=exp.checkpoint_every, score_fn=score_fn)
    wall = time.perf_counter() - t0

    phi, field = trainer.selected_networks()
    if trainer.best is not None:
        log.info("kept the iterate of iteration %d (held-out score %.2f)", trainer.best["iteration"],
                 trainer.best["score"])
    tmap = TransportMap(exp.manifold, phi.eval(), field.eval())
    g = torch.Generator().manual_seed(exp.seed + 1)
    samples, numbers = evaluate_transport(exp.manifold, tmap, exp.source, exp.target, exp.eval, g, exp.device)
    numbers.update({"train_wall_time_s": wall, "iterations": trainer.iteration, "compiled": trainer.compiled,
                    "selected_iteration": trainer.best["iteration"] if trainer.best else trainer.iteration,
                    "final_objective": trainer.history.objective[-1] if trainer.history.objective else None,
                    "seed": exp.seed, "manifold": exp.manifold.name})
    np.savez(out_dir / "samples.npz", **samples)
    (out_dir / "metrics.json").write_text(json.dumps(numbers, indent=2) + "\n")
    (out_dir / "history.json").write_text(json.dumps(
        {"iteration": trainer.history.iterations, "objective": trainer.history.objective}) + "\n")
    from otm.plots import plot_transport

    title = parse_title(exp.cfg) or f"OT on {type(exp.manifold).__name__}"
    plot_transport(exp.manifold, samples, out_dir, title=title)
    log.info("energy distance / floor: forward %.2f, backward %.2f; cost / exact: forward %.3f, backward %.3f",
             numbers["ed_forward_ratio"], numbers["ed_backward_ratio"], numbers["cost_forward_ratio"],
             numbers["cost_backward_ratio"])
    return numbers
