"""`otm train`'s pipeline: from typed settings to a trained, evaluated transport map.

:class:`TransportSetup` builds and checks the run (manifold, P, Q, device, memory) before any work;
:func:`train_transport` trains, picks the forward map and evaluates, returning the numbers, the
samples and the history (the command writes them).
"""

from __future__ import annotations

import logging
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from otm import metrics, stopping
from otm.distributions import DistributionConfigError, build_distribution
from otm.manifolds import Manifold, build_manifold
from otm.networks import build_networks
from otm.resources import check_memory
from otm.settings import ConfigError, MapSettings, NetworkSettings, OptimizerSettings, TrainConfig, resolve_device
from otm.transport.checkpoint import restore_trainer
from otm.transport.compiled import resolve_compile
from otm.transport.entropic import fit_entropic_potential, uses_entropic
from otm.transport.evaluate import evaluate_transport
from otm.transport.known_maps import known_problem, uvp_scores
from otm.transport.maps import TransportMap
from otm.transport import exact_solvers
from otm.transport.semi_discrete import SemiDiscreteMap, balanced_potential
from otm.transport.trainer import TrainData, Trainer

log = logging.getLogger(__name__)

#: final objective / exact OT cost above which a run is reported as diverged
DIVERGED = 10.0
#: the forward numbers of the paper's map that metrics.json also reports when another map was chosen
GRADIENT_KEYS = ("ed_forward_ratio", "cost_forward_ratio", "map_rms_forward", "low_density_share_forward")


def build_trainer(manifold: Manifold, net: NetworkSettings, opt: OptimizerSettings, seed: int, device,
                  cond: torch.Tensor | None = None, compile: bool = False, data: TrainData | None = None) -> Trainer:
    """Seeded phi and U on ``device`` and their :class:`Trainer` (`otm train` and :mod:`otm.api`).

    ``cond`` (n, m): training observations of a conditional map; the networks then read y in R^m,
    standardised by these observations' mean and std (set before the trainer copies them for averaging).
    ``data``: the training samples of an unconditional map, from which phi's entropic part is fitted
    where ``net.entropic`` asks for it (:mod:`otm.transport.entropic`).
    """
    cond_dim = 0 if cond is None else int(cond.shape[-1])
    phi, field = build_networks(manifold, net, seed, device, cond_dim=cond_dim)
    if cond is not None:
        for module in (phi, field):
            module.standardise_condition(cond.to(device))
    elif data is not None and uses_entropic(net, manifold):
        phi.set_fixed_part(fit_entropic_potential(manifold, data.p, data.q, net.entropic_atoms,
                                                  net.entropic_sources, net.entropic_eps).to(device),
                           train_network=net.entropic_network)
    return Trainer(manifold, phi, field, opt, seed=seed, device=device, compile=compile)


class TransportSetup:
    """The manifold, P, Q and device of one `otm train` run, built and checked."""

    def __init__(self, settings: TrainConfig):
        self.settings = settings
        self.device = torch.device(resolve_device(settings.device))
        self.manifold = build_manifold(settings.manifold.name, **settings.manifold.params())
        try:
            self.source = build_distribution(self.manifold, settings.distribution.source, "distribution.source")
            self.target = build_distribution(self.manifold, settings.distribution.target, "distribution.target")
        except DistributionConfigError as e:
            raise ConfigError(str(e)) from e
        # a finite set of points (distribution=files) sets rows aside for everything that is not training;
        # self.source / self.target are what held-out work draws from
        g = torch.Generator().manual_seed(settings.seed + 6)
        try:
            self.train_source, self.source = self.source.split(settings.data.held_out, g)
            self.train_target, self.target = self.target.split(settings.data.held_out, g)
        except ValueError as e:
            raise ConfigError(str(e)) from e
        self.compile = resolve_compile(settings.compile, settings.optimizer.iterations)
        if settings.map.forward == "empirical" and exact_solvers.exact_solver(self.manifold) is None:
            raise ConfigError(f"map.forward='empirical': manifold.name={settings.manifold.name} has no fast exact "
                              f"OT solver (otm.transport.exact_solvers registers one for the circle); use auto or semi_discrete")
        check_memory(self.memory_needs())

    def memory_needs(self) -> list[tuple[str, object, float]]:
        """(key, value, bytes) of the large allocations: the training samples, the evaluation samples and
        the exact reference (the LP's dense cost matrix, or a fast solver's sorted samples)."""
        s, m = self.settings, self.manifold
        point = 8 * max(1, math.prod(m.point_shape))  # bytes a point, float64 where the metrics cast
        # sampling builds tangent vectors and intermediate points next to the result: about 4x the points
        needs = [("data.n_train", s.data.n_train, 2 * 4 * s.data.n_train * point),
                 ("eval.n", s.eval.n, 4 * s.eval.n * point * (s.eval.repeats + s.eval.trajectory_steps))]
        if s.map.builds("semi_discrete"):
            # the semi-discrete balance: POT's LP holds the float64 cost and plan, and a copy
            n = min(s.map.sources, s.data.n_train) * min(s.map.atoms, s.data.n_train)
            needs.append(("map.sources", s.map.sources, 3 * 8 * n))
        if exact_solvers.exact_solver(m) is None:
            # POT's emd2 holds the float64 cost matrix and the plan (n x n each) and its network copies
            needs.append(("eval.n_exact", s.eval.n_exact, 3 * 8 * s.eval.n_exact ** 2))
        else:
            needs.append(("eval.n_reference", s.eval.n_reference, 4 * 4 * s.eval.n_reference * point))
            if s.map.builds("empirical"):
                needs.append(("map.empirical_samples", s.map.empirical_samples,
                              4 * 4 * s.map.empirical_samples * point))
        return needs

    def build(self) -> tuple[Trainer, TrainData]:
        """Seeded networks, trainer and training data."""
        s = self.settings
        if s.threads:
            torch.set_num_threads(s.threads)
        g = torch.Generator().manual_seed(s.seed)
        data = TrainData(p=self.train_source.sample(s.data.n_train, g).to(self.device),
                         q=self.train_target.sample(s.data.n_train, g).to(self.device))
        trainer = build_trainer(self.manifold, s.network, s.optimizer, s.seed, self.device, compile=self.compile,
                                data=data)
        trainer.meta = {"manifold": self.manifold.name, "network": asdict(s.network),
                        "embed_dim": self.manifold.embed_dim, "tangent_dim": self.manifold.tangent_dim}
        return trainer, data

    def evaluated_on(self) -> str:
        """What the evaluation and the held-out selection draw: fresh draws of P and Q, rows of the files set
        aside from training (data.held_out), or, with nothing set aside, the training rows themselves."""
        finite = self.source.finite or self.target.finite
        if not finite:
            return "fresh draws"
        return "held-out rows" if self.settings.data.held_out > 0 else "the training rows"

    def held_out_score(self):
        """score(phi, U) = ED(T(P'), Q') / floor + ED(T^-1(Q'), P') / floor on fixed held-out samples.

        The held-out sets come from their own seed, independent of training and final evaluation.
        """
        ev = self.settings.eval
        g = torch.Generator().manual_seed(self.settings.seed + 2)
        n, m, dev = ev.n, self.manifold, self.device
        p_val, q_val = self.source.sample(n, g).to(dev), self.target.sample(n, g).to(dev)
        floor_q = metrics.noise_floor(m, lambda k: self.target.sample(k, g).to(dev), n, ev.repeats)
        floor_p = metrics.noise_floor(m, lambda k: self.source.sample(k, g).to(dev), n, ev.repeats)

        def score(phi, field) -> float:
            tmap = TransportMap(m, phi, field)
            return (metrics.energy_distance(m, tmap.forward(p_val), q_val) / floor_q
                    + metrics.energy_distance(m, tmap.backward(q_val), p_val) / floor_p)

        return score


    def forward_maps(self, phi, field, data: TrainData) -> dict[str, TransportMap]:
        """The forward maps ``map.forward`` asks for (auto: all of them), by name."""
        ms: MapSettings = self.settings.map
        m = self.manifold
        maps = {"gradient": TransportMap(m, phi, field)}
        if ms.forward == "gradient":
            return maps
        if ms.builds("semi_discrete"):
            atoms = data.q[:ms.atoms]  # the training samples are i.i.d.: the first ones are a sample
            psi = balanced_potential(m, data.p[:ms.sources], atoms)
            maps["semi_discrete"] = TransportMap(m, phi, field, SemiDiscreteMap(m, atoms, psi))
            maps["semi_discrete_refined"] = TransportMap(m, phi, field,
                                                         SemiDiscreteMap(m, atoms, psi, field, ms.refine_steps))
        if ms.builds("empirical") and exact_solvers.exact_solver(m) is not None:
            # the exact map between two large samples, interpolated between them; where the optimal map
            # splits, a source point's image across the gap hangs on its rank to ~n^-1/2, so n matters
            g = torch.Generator().manual_seed(self.settings.seed + 4)
            n = ms.empirical_samples
            _, fmap = exact_solvers.exact_transport(m, self.train_source.sample(n, g), self.train_target.sample(n, g))
            maps["empirical"] = TransportMap(m, phi, field, fmap)
        return maps if ms.forward == "auto" else {ms.forward: maps[ms.forward]}

    def choose_forward_map(self, maps: dict[str, TransportMap]) -> tuple[str, dict[str, float]]:
        """The map with the lowest forward energy distance / floor on held-out samples, and every map's score.

        The held-out samples come from their own seed, apart from training, the held-out selection of
        iterates and the final evaluation; all maps are scored on the same draws.
        """
        if len(maps) == 1:
            return next(iter(maps)), {}
        ev, m, dev = self.settings.eval, self.manifold, self.device
        g = torch.Generator().manual_seed(self.settings.seed + 3)
        draws = [(self.source.sample(ev.n, g).to(dev), self.target.sample(ev.n, g).to(dev))
                 for _ in range(ev.repeats)]
        floor = metrics.noise_floor(m, lambda k: self.target.sample(k, g).to(dev), ev.n, ev.repeats)
        scores = {name: sum(metrics.energy_distance(m, tmap.forward(p), q) for p, q in draws) / ev.repeats / floor
                  for name, tmap in maps.items()}
        return min(scores, key=scores.get), scores


def _known_map_scores(exp: TransportSetup, maps: dict[str, TransportMap], forward_map: str,
                      data: TrainData) -> dict[str, float]:
    """uvp_forward / uvp_backward (and p95_*) of the reported maps where the run's P and Q have a known
    optimal map (:func:`otm.transport.known_maps.known_problem`), on fresh draws of their own seed; with
    another forward map than the paper's, the paper's as uvp_forward_gradient; where the manifold has a
    fast exact solver, uvp_forward_between_samples: the exact map between the training samples themselves
    (what a plug-in estimator reaches with this data). {} where no optimal map is known."""
    problem = known_problem(exp.manifold, exp.source, exp.target)
    if problem is None:
        return {}
    dev, n = exp.device, exp.settings.eval.n

    def on_device(fn):
        return lambda z: torch.cat([fn(b.to(dev)).cpu() for b in torch.split(z, 8192)])

    def forward_uvp(fn, backward=None) -> dict[str, float]:
        # every map on the same fresh pairs
        return uvp_scores(problem, fn, backward, n, torch.Generator().manual_seed(exp.settings.seed + 5))

    tmap = maps[forward_map]
    out = forward_uvp(on_device(tmap.forward), on_device(tmap.backward))
    if forward_map != "gradient":
        paper = TransportMap(exp.manifold, tmap.phi, tmap.field)
        out["uvp_forward_gradient"] = forward_uvp(on_device(paper.forward))["uvp_forward"]
    if exact_solvers.exact_solver(exp.manifold) is not None:
        _, sample_map = exact_solvers.exact_transport(exp.manifold, data.p.cpu(), data.q.cpu())
        out["uvp_forward_between_samples"] = forward_uvp(sample_map)["uvp_forward"]
    return out


@dataclass
class TransportResult:
    """What a training run produced: metrics.json's numbers, samples.npz's arrays, the objective's history."""

    manifold: Manifold
    numbers: dict
    samples: dict[str, np.ndarray]
    history: dict[str, list]


def train_transport(exp: TransportSetup | TrainConfig, checkpoint: Path | None = None,
                    resume: bool = False) -> TransportResult:
    """Train (or, with ``resume``, continue from ``checkpoint``) the map of a setup (or of its settings)
    and evaluate it."""
    exp = exp if isinstance(exp, TransportSetup) else TransportSetup(exp)
    settings = exp.settings
    trainer, data = exp.build()
    if resume:
        restore_trainer(trainer, checkpoint, map_location=exp.device)
        log.info("resumed from %s at iteration %d", checkpoint, trainer.iteration)
    s = settings
    log.info("training %s -> %s on %s, %d iterations", s.distribution.source.get("kind"),
             s.distribution.target.get("kind"), exp.manifold, s.optimizer.iterations)
    if uses_entropic(s.network, exp.manifold) and not s.network.entropic_network:
        log.info("phi is its entropic part alone (network.entropic_network=false): the forward map "
                 "exp(-grad phi) is fixed before training, and the iterations train U, the backward map")
    score_fn = exp.held_out_score() if s.eval.every else None
    trainer.fit(data, checkpoint_path=checkpoint, checkpoint_every=s.checkpoint_every, score_fn=score_fn,
                score_every=s.eval.every, score_from=s.eval.select_from)

    stopping.check()
    phi, field = trainer.selected_networks()
    if trainer.best is not None:
        log.info("kept the iterate of iteration %d (held-out score %.2f)", trainer.best["iteration"],
                 trainer.best["score"])
    maps = exp.forward_maps(phi.eval(), field.eval(), data)
    stopping.check()
    forward_map, scores = exp.choose_forward_map(maps)
    if scores:
        log.info("forward map: %s (held-out forward energy distance / floor: %s)", forward_map,
                 ", ".join(f"{k} {v:.2f}" for k, v in scores.items()))
    g = torch.Generator().manual_seed(s.seed + 1)
    samples, numbers = evaluate_transport(exp.manifold, maps[forward_map], exp.source, exp.target, s.eval, g,
                                          exp.device)
    # the paper's map on the same evaluation draws, next to the chosen one (docs/accuracy.md): a sweep over
    # network keys scores the networks by these, as the chosen map may not read them
    paper = numbers
    if forward_map != "gradient":
        g = torch.Generator().manual_seed(s.seed + 1)
        _, paper = evaluate_transport(exp.manifold, TransportMap(exp.manifold, phi, field), exp.source, exp.target,
                                      s.eval, g, exp.device)
    numbers.update({f"{k}_gradient": paper[k] for k in GRADIENT_KEYS if k in paper})
    numbers.update(_known_map_scores(exp, maps, forward_map, data))
    numbers.update({"forward_map": forward_map, **{f"forward_score_{k}": v for k, v in scores.items()},
                    "train_wall_time_s": trainer.train_seconds, "iterations": trainer.iteration,
                    "compiled": trainer.compiled,
                    "selected_iteration": trainer.best["iteration"] if trainer.best else trainer.iteration,
                    "final_objective": trainer.history.objective[-1] if trainer.history.objective else None,
                    "seed": s.seed, "manifold": exp.manifold.name, "evaluated_on": exp.evaluated_on()})
    j, c = numbers["final_objective"], numbers.get("cost_exact")
    if j is not None and c:
        # J estimates the transport cost at the saddle point; far above it, phi grew where U could not follow
        numbers["objective_over_exact_cost"] = j / c
        if abs(j) > DIVERGED * c:
            log.warning("the objective ended at %.3g, %.3gx the exact OT cost %.3g: the max-min game diverged and "
                        "the networks' maps (the backward map, the paper's forward map) are unreliable; "
                        "optimizer.lipschitz_penalty=1 bounds grad phi (docs/guide.md)", j, j / c, c)
    log.info("energy distance / floor: forward (%s map) %.2f, backward (exp(-U)) %.2f; cost / exact: forward %.3f, "
             "backward %.3f", forward_map, numbers["ed_forward_ratio"], numbers["ed_backward_ratio"],
             numbers["cost_forward_ratio"], numbers["cost_backward_ratio"])
    if "uvp_forward" in numbers:
        log.info("L2-UVP against the exact optimal map: forward (%s map) %.3f%%, backward (exp(-U)) %.3f%%%s",
                 forward_map, numbers["uvp_forward"], numbers["uvp_backward"],
                 f"; the exact map between the training samples {numbers['uvp_forward_between_samples']:.3f}%"
                 if "uvp_forward_between_samples" in numbers else "")
    history = {"iteration": trainer.history.iterations, "objective": trainer.history.objective}
    return TransportResult(exp.manifold, numbers, samples, history)
