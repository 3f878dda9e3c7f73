"""`otm filter`: any registered state-space model from a config, with outputs and checkpoints.

Static mode: one observation y (``model.y`` or simulated from a true state drawn from the prior),
the conditional map T(x, y) = exp_x(-U(x, y)) trained on joint samples (eq. max-min-OT-FPF) and
applied at y to prior particles, SIR on the same particles, and the model's exact reference
posterior.

Dynamic mode: the filters of ``filter.filters`` (the sequential OT filter of Al-Jarrah et al.
(2023), SIR, EnKF, the invariant EKF) on the same simulated runs, scored by the model's errors
at every tick, for each setup of ``filter.u_assumed``. Nothing here depends on which model runs.
"""

from __future__ import annotations

import json
import logging
import math
import signal
import threading
import time
import zlib
from contextlib import contextmanager
from dataclasses import asdict, replace

import numpy as np
import torch

from otm.filtering.conditional import ConditionalMap, LocalisedPrior, joint_training_data
from otm.filtering.filters import FILTERS
from otm.filtering.model import Simulation, build_model
from otm.filtering.sequential import run_filters
from otm.filtering.sir import sir_update
from otm.manifolds import build_manifold
from otm.metrics import energy_distance, goodness_of_fit, mode_masses, noise_floor
from otm.networks import build_networks
from otm.resources import check_memory
from otm.rundir import HISTORY, RunDir
from otm.settings import ConfigError, FilterConfig, require, resolve_device
from otm.transport.checkpoint import (CheckpointError, check_compatible, load_checkpoint, restore_trainer,
                                      save_checkpoint)
from otm.transport.compiled import resolve_compile
from otm.transport.trainer import Trainer, TrainData, TrainingInterrupted

log = logging.getLogger(__name__)


def _sub_seed(seed: int, *tags) -> int:
    """A deterministic 63-bit seed for one stream (truth, particles, training, ...) of one run."""
    words = [int(seed) & 0xFFFFFFFF] + [t if isinstance(t, int) else zlib.crc32(t.encode()) for t in tags]
    return int(np.random.SeedSequence(words).generate_state(2, np.uint64)[0] >> np.uint64(1))


def _generator(seed: int, *tags) -> torch.Generator:
    return torch.Generator().manual_seed(_sub_seed(seed, *tags))


def _number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _observation_setting(y, m: int) -> torch.Tensor | None:
    """model.y as a tensor (m,), checked against the sensor's observation dimension."""
    if y is None:
        return None
    if _number(y) and m == 1:
        y = [y]
    require(isinstance(y, (list, tuple)) and all(_number(v) for v in y), "model.y", y,
            f"must be null or a list of {m} numbers (this model observes {m} value(s))")
    require(len(y) == m, "model.y", y, f"must have length {m} (the model's observation dimension), got {len(y)}")
    t = torch.tensor([float(v) for v in y])
    require(bool(torch.isfinite(t).all()), "model.y", list(y),
            f"must be finite numbers (no nan or inf, |y| < {torch.finfo(t.dtype).max:.1e}), or null to simulate one")
    return t


#: how many nats an observation's log-evidence may fall below the least likely simulated reading
EVIDENCE_MARGIN = 20.0
#: simulated readings (prior draws observed through the model) the observation is compared with
EVIDENCE_READINGS = 200


def _log_evidence(model, y: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """Monte-Carlo log p(y) = log mean_i p(y | x_i) over the particles x (float64), for y (m,) or (R, m)."""
    ll = model.log_likelihood(y.double(), x).double()
    return torch.logsumexp(ll, -1) - math.log(ll.shape[-1])


def check_observation(model, y: torch.Tensor, prior_particles: torch.Tensor,
                      generator: torch.Generator | None = None, key: str = "model.y", refuse: bool = True,
                      margin: float = EVIDENCE_MARGIN, readings: int = EVIDENCE_READINGS) -> dict:
    """How likely the model makes the observation y: its log-evidence next to simulated readings'.

    log p(y) ~= logmeanexp_i log p(y | x_i) over the prior particles, and the same for ``readings``
    observations y_j = model.observe(x_j) of fresh prior draws x_j. A y more than ``margin`` nats
    below the least likely y_j no state of the prior explains (wrong units, noise_std too small):
    ConfigError naming ``key`` when ``refuse``, else a warning; below the least likely but within the
    margin, a warning. Returns observation_log_evidence, observation_evidence_quantile (the fraction of
    simulated readings with lower evidence) and the simulated range, for the run's numbers.
    """
    g = torch.Generator().manual_seed(0) if generator is None else generator
    x = prior_particles.detach().cpu().double()
    sims = model.observe(model.sample_prior(readings, g).double(), g)      # (readings, m)
    sim_ev = _log_evidence(model, sims, x)                                  # (readings,)
    ev = float(_log_evidence(model, torch.as_tensor(y).detach().cpu(), x))
    lo, hi = float(sim_ev.min()), float(sim_ev.max())
    out = {"observation_log_evidence": ev,
           "observation_evidence_quantile": float((sim_ev < ev).double().mean()),
           "observation_simulated_log_evidence": [lo, float(sim_ev.median()), hi]}
    if not ev >= lo - margin:  # also a nan or -inf evidence
        y_list = [round(v, 6) for v in torch.as_tensor(y).reshape(-1).tolist()]
        msg = (f"{key}={y_list}: no state of the prior makes this reading likely (log-evidence {ev:.3g}; "
               f"simulated readings {lo:.3g} to {hi:.3g}); check the units or model.noise_std")
        if refuse:
            raise ConfigError(msg)
        log.warning("%s", msg)
    elif ev < lo:
        log.warning("%s: an unlikely reading: log-evidence %.3g is below all %d simulated readings (%.3g to %.3g)",
                    key, ev, readings, lo, hi)
    return out


class FilterExperiment:
    """The manifold, model, device and observation of one `otm filter` run."""

    def __init__(self, settings: FilterConfig):
        self.cfg = settings
        self.seed = settings.seed
        self.device = torch.device(resolve_device(settings.device))
        self.manifold = build_manifold(settings.manifold.name, **settings.manifold.params())
        self.model = build_model(settings.model)
        self.y = _observation_setting(settings.model.y, self.model.obs_dim)
        self.opt = settings.optimizer
        f = settings.filter
        # the trainings of one process share the compiled steps: a dynamic run counts all its steps
        later = self.opt.iterations if f.warm_start else f.iterations_first
        total = f.iterations_first + (f.steps - 1) * later if settings.dynamic else self.opt.iterations * f.stages
        self.compile = resolve_compile(settings.compile, total)
        if settings.dynamic:
            build_filters(self, f.filters, 0)   # a filter that cannot run this model: refused at start-up
        elif f.stages > 1:
            require(self.model.noise_std is not None, "filter.stages", f.stages,
                    f"1 for model.kind={settings.model.kind}: tempering needs additive Gaussian observation "
                    f"noise (the model has no noise_std)")
        check_memory(self.memory_needs())

    def memory_needs(self) -> list[tuple[str, object, float]]:
        """(key, value, bytes) of the large allocations: training pairs, particles, the exact reference."""
        cfg, f = self.cfg, self.cfg.filter
        pair = 8 * (max(1, math.prod(self.manifold.point_shape)) + self.model.obs_dim)  # float64 bytes
        if cfg.dynamic:
            # every simulation's particles with obs_per_particle observations each (the OT filter's
            # training pairs), every filter's particles, its estimate at every tick, the first
            # simulation's particles at every tick (at most) for the figures
            k = len(f.filters)
            train = f.simulations * f.particles * f.obs_per_particle * pair * 4
            held = k * f.simulations * f.particles * pair * 3 + k * f.simulations * (f.steps + 1) * pair * 2
            return [("filter.particles", f.particles, train + held + k * (f.steps + 1) * f.particles * pair)]
        # the exact reference: as many points as the product of its sizes (a grid, or weighted proposals)
        exact_points = math.prod(cfg.model.exact.values()) if cfg.model.exact else 0
        return [("data.n_train", cfg.data.n_train, 4 * cfg.data.n_train * pair),
                ("filter.particles", f.particles, 4 * f.particles * pair * (2 * cfg.eval.repeats + 2)),
                ("model.exact", "{" + ", ".join(f"{k}: {v}" for k, v in cfg.model.exact.items()) + "}",
                 6 * exact_points * pair)]

    def networks(self, seed: int, runs: int = 1, standardise_state: bool = False):
        """Fresh seeded conditional networks (phi, U) on the device, ``runs`` of them stacked."""
        return build_networks(self.manifold, self.cfg.network, seed, self.device, cond_dim=self.model.obs_dim,
                              runs=runs, standardise_state=standardise_state)

    def meta(self) -> dict:
        return {"manifold": self.manifold.name, "network": asdict(self.cfg.network),
                "embed_dim": self.manifold.embed_dim, "tangent_dim": self.manifold.tangent_dim,
                "cond_dim": self.model.obs_dim, "mode": self.cfg.model.mode, "model": self.cfg.model.name}

    def to_device(self, data: TrainData) -> TrainData:
        dev = self.device
        return replace(data, p=data.p.to(dev), q=data.q.to(dev), p_cond=data.p_cond.to(dev),
                       q_cond=data.q_cond.to(dev))


# ---- shared pieces ----------------------------------------------------------------------

def _native(x: torch.Tensor) -> np.ndarray:
    return x.detach().cpu().numpy()


class _StopFlag:
    """Turns SIGINT/SIGTERM into a flag checked between filter steps (the trainer has its own)."""

    def __init__(self):
        self.signum: int | None = None

    def __call__(self, signum, frame):
        self.signum = signum


@contextmanager
def _catch_signals():
    flag = _StopFlag()
    old = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            old[sig] = signal.signal(sig, flag)
    try:
        yield flag
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)


# ---- static mode ------------------------------------------------------------------------

def _observation(exp: FilterExperiment):
    """(y (m,), x_true (point) or None): model.y, or an observation of a true state drawn from the prior."""
    if exp.y is not None:
        return exp.y, None
    g = _generator(exp.seed, "truth")
    x_true = exp.model.sample_prior(1, g)
    return exp.model.observe(x_true, g)[0], x_true[0]


def _exact_reference(exp: FilterExperiment, y: torch.Tensor):
    """(points, weights, resampler, extra metrics) of the model's exact posterior."""
    ref = exp.model.reference_posterior(y, exp.cfg.model.exact, _generator(exp.seed, "exact"))
    if ref is None:
        raise ConfigError(f"model.kind={exp.cfg.model.kind}: has no exact reference posterior, which the static "
                          f"runner scores against")
    pts, w, sampler, extra = ref
    ess, n = extra.get("exact_ess"), exp.cfg.filter.particles
    if ess is not None and ess < 20 * n:
        log.warning("exact reference: ESS %.0f is small next to filter.particles=%d; raise model.exact.*", ess, n)
    return pts, w, sampler, extra


def _stability(monitored: list[dict]) -> dict:
    """Final iterate against the best seen during training (energy-distance ratio and objective)."""
    if not monitored:
        return {}
    best = min(monitored, key=lambda h: h["ed_ot_ratio"])
    final = monitored[-1]
    out = {"monitored_every": monitored[1]["iteration"] - monitored[0]["iteration"] if len(monitored) > 1 else None,
           "ed_ot_ratio_best": best["ed_ot_ratio"], "ed_ot_ratio_best_iteration": best["iteration"],
           "ed_ot_ratio_final": final["ed_ot_ratio"],
           "ed_final_over_best": final["ed_ot_ratio"] / best["ed_ot_ratio"] if best["ed_ot_ratio"] > 0 else None}
    if final["objective"] is not None and best["objective"] is not None:
        # J estimates the expected transport cost (> 0); a diverging run drifts far from it
        out.update(objective_final=final["objective"], objective_at_best=best["objective"],
                   objective_final_over_at_best=(final["objective"] / best["objective"]
                                                 if best["objective"] else None))
    return out


def _stage_file(k: int) -> str:
    """The checkpoint a finished tempering stage k (0-based, not the last) keeps."""
    return f"stage-{k + 1}.pt"


def _stage_trainer(exp: FilterExperiment, data: TrainData, k: int, stages: int, local: bool = False) -> Trainer:
    """Fresh networks and their trainer for tempering stage k of ``stages`` (stage 0: the run's seed).

    Later stages start on particles the earlier ones contracted, and a localised prior is
    concentrated from the start: their networks standardise the embedded points on them.
    """
    seed = exp.seed if k == 0 else _sub_seed(exp.seed, "stage", k) % 2 ** 31
    concentrated = k > 0 or local
    phi, field = exp.networks(seed, standardise_state=concentrated)
    for net in (phi, field):
        net.standardise_condition(data.p_cond)
        if concentrated:
            net.standardise_state(data.p)
    trainer = Trainer(exp.manifold, phi, field, exp.opt, seed=seed, device=exp.device, compile=exp.compile)
    trainer.meta = exp.meta() if stages == 1 else {**exp.meta(), "stage": k, "stages": stages}
    return trainer


def _restore_stage(trainer: Trainer, run: RunDir, k: int, stages: int, resume: bool, device) -> bool:
    """On resume, restore stage k: True when it had finished (its stage file), else from the checkpoint
    when that holds stage k (an unfinished stage trains on from it)."""
    if not resume:
        return False
    if k < stages - 1 and run.file(_stage_file(k)).is_file():
        restore_trainer(trainer, run.file(_stage_file(k)), map_location=device)
        return True
    if load_checkpoint(run.checkpoint).get("meta", {}).get("stage", 0) == k:
        restore_trainer(trainer, run.checkpoint, map_location=device)
        log.info("resumed %sfrom %s at iteration %d", "" if stages == 1 else f"stage {k + 1}/{stages} ",
                 run.checkpoint, trainer.iteration)
    return False


def _push(cmap: ConditionalMap, points: list[torch.Tensor], y: torch.Tensor, device) -> list[torch.Tensor]:
    """Each point set moved by the conditional map at the observation y (on the device, returned on the CPU)."""
    return [cmap.apply(p.to(device), y.to(device)).cpu() for p in points]


def run_static(exp: FilterExperiment, run: RunDir, resume: bool = False) -> dict:
    """The static example in ``run``: the conditional map, SIR and the exact posterior at one observation."""
    model, m, cfg = exp.model, exp.manifold, exp.cfg
    s, n, repeats = cfg.model, cfg.filter.particles, cfg.eval.repeats
    out_dir = run.path
    y, x_true = _observation(exp)
    prior = model.sample_prior(n, _generator(exp.seed, "particles"))
    # a reading no state explains gives a meaningless posterior: refuse it before training
    evidence = check_observation(model, y, prior, _generator(exp.seed, "evidence"), refuse=exp.y is not None)
    stages = cfg.filter.stages
    log.info("%s: y = %s%s; training the conditional map on %s, %d iterations%s", s.name,
             [round(v, 4) for v in y.tolist()], "" if x_true is None else f" (true state {x_true.tolist()})",
             m, exp.opt.iterations, "" if stages == 1 else f" in each of {stages} tempering stages")
    # the exact posterior and fixed evaluation sets: `repeats` prior draws (the first is the
    # particle set saved) and as many exact draws, so the monitored iterates are compared on
    # the same points and one energy distance's +-70% scatter is averaged down
    exact, exact_w, ref, extra = _exact_reference(exp, y)
    g = _generator(exp.seed, "eval")
    priors = [prior] + [model.sample_prior(n, g) for _ in range(repeats - 1)]
    refs = [ref(n, g) for _ in range(repeats)]
    floor = noise_floor(m, lambda k: ref(k, g), n, repeats)

    def ed_ratio(samples: list[torch.Tensor]) -> tuple[float, float]:
        ed = sum(energy_distance(m, a, b) for a, b in zip(samples, refs)) / len(refs)
        return ed, (ed / floor if floor > 0 else float("nan"))

    hist_path = run.file(HISTORY)
    monitored: list[dict] = []
    if resume and hist_path.exists():
        monitored = json.loads(hist_path.read_text()).get("monitor", [])

    # stage k moves the last stage's particles by a map trained for the likelihood L^(1/stages)
    # (stages = 1: the paper's single map from the prior); the evaluation sets ride along.
    # Localised: the map moves draws of the prior given a reading near y (LocalisedPrior), not
    # the prior draws SIR weights
    stage_model = model if stages == 1 else model.tempered(stages)
    x_stage, y_stage, moved = None, None, priors
    local = cfg.filter.localise < 1.0
    if local:
        lp = LocalisedPrior(model, y, cfg.filter.localise, _generator(exp.seed, "localise"))
        g_src = _generator(exp.seed, "sources")
        moved = sources = [lp.sample(n, g_src)[0] for _ in range(repeats)]
        x_stage, y_stage = lp.sample(cfg.data.n_train, _generator(exp.seed, "train"))
        log.info("localised prior: readings within %.3g prior-predictive stds of y (%.1f%% of simulations)",
                 lp.radius, 100 * lp.keep)
    train_seconds, iterations = 0.0, 0
    for k in range(stages):
        last = k == stages - 1
        tag = ("train",) if k == 0 else ("train", "stage", k)
        data = joint_training_data(stage_model, cfg.data.n_train, _generator(exp.seed, *tag), x=x_stage, y=y_stage)
        trainer = _stage_trainer(exp, data, k, stages, local)
        done = _restore_stage(trainer, run, k, stages, resume, exp.device)
        if last:
            def monitor(tr, base=moved) -> None:
                _, ratio = ed_ratio(_push(ConditionalMap.from_trainer(tr), base, y, exp.device))
                obj = tr.history.objective[-1] if tr.history.objective else None
                monitored.append({"iteration": tr.iteration, "objective": obj, "ed_ot_ratio": ratio})
                run.write_json(HISTORY, {"iteration": tr.history.iterations, "objective": tr.history.objective,
                                         "monitor": monitored})

            monitored[:] = [h for h in monitored if h["iteration"] <= trainer.iteration]
        if not done:
            trainer.fit(exp.to_device(data), checkpoint_path=run.checkpoint, checkpoint_every=cfg.checkpoint_every,
                        monitor=monitor if last else None, monitor_every=cfg.eval.every if last else 0)
            if not last:
                save_checkpoint(run.file(_stage_file(k)), load_checkpoint(run.checkpoint))
        cmap = ConditionalMap.from_trainer(trainer)
        moved = _push(cmap, moved, y, exp.device)
        if not last:
            x_stage, y_stage = _push(cmap, [data.p], y, exp.device)[0], None
        train_seconds += trainer.train_seconds
        iterations += trainer.iteration
        if stages > 1:
            log.info("stage %d/%d: energy distance / floor to the exact posterior %.2f", k + 1, stages,
                     ed_ratio(moved)[1])

    ots = moved
    ot = ots[0]
    if local:
        # what the map adds: the localised prior's own distance to the posterior next to the map's
        extra = {**extra, "localise_radius": lp.radius, "localise_simulations": lp.simulations,
                 "ed_source_ratio": ed_ratio(sources)[1]}
    g_sir = _generator(exp.seed, "sir")
    sirs = [sir_update(model, p, y, g_sir) for p in priors]
    sir = sirs[0]

    numbers = {"model": s.name, "manifold": m.name, "y": y.tolist(),
               "x_true": None if x_true is None else x_true.tolist(), "particles": n, "eval_repeats": repeats}
    for key, pts in (("ot", ots), ("sir", sirs), ("prior", priors)):
        numbers[f"ed_{key}"], numbers[f"ed_{key}_ratio"] = ed_ratio(pts)
    numbers["ed_floor"] = floor
    test = goodness_of_fit(m)
    if test is not None:
        # against a large exact sample, so the test sees the particles' error, not the reference's
        big = ref(max(20 * n, 20_000), g)
        for key, pts in (("ot", ot), ("sir", sir)):
            numbers.update({f"{name}_{key}": v for name, v in test(m, pts, big).items()})
    numbers.update(extra)
    numbers.update(evidence)

    modes = model.consistent_states(y)
    if modes is not None:
        numbers["consistent_states"] = modes.tolist()
        r = cfg.eval.mode_radius
        numbers["mode_radius"] = r
        numbers["mode_mass"] = {"ot": mode_masses(m, ot, modes, r), "sir": mode_masses(m, sir, modes, r),
                                "exact": mode_masses(m, exact, modes, r, exact_w)}
    for key, pts in (("ot", ot), ("sir", sir)):
        numbers.update({f"{key}_{name}": v for name, v in model.summary(pts).items()})
    numbers.update({"train_wall_time_s": train_seconds, "iterations": iterations, "stages": stages,
                    "compiled": trainer.compiled,
                    "final_objective": trainer.history.objective[-1] if trainer.history.objective else None,
                    "seed": exp.seed, "key_metric": numbers["ed_ot_ratio"]})
    numbers["stability"] = _stability(monitored)

    arrays = {"prior": _native(prior), "ot": _native(ot), "sir": _native(sir), "exact": _native(exact),
              "exact_weights": _native(exact_w), "y": _native(y)}
    if x_true is not None:
        arrays["x_true"] = _native(x_true)
    if local:
        arrays["ot_source"] = _native(sources[0])   # the localised prior draws the map moved
    np.savez(out_dir / "posterior.npz", **arrays)
    run.write_json(HISTORY, {"iteration": trainer.history.iterations, "objective": trainer.history.objective,
                             "monitor": monitored})

    from otm.plots import filtering as fplots

    fplots.static_figures(model, out_dir, arrays, None if modes is None else _native(modes), s, extra, cfg.title)
    log.info("energy distance / floor to the exact posterior: OT %.2f, SIR %.2f (prior %.2f)%s",
             numbers["ed_ot_ratio"], numbers["ed_sir_ratio"], numbers["ed_prior_ratio"],
             "" if modes is None else f"; mode masses OT {numbers['mode_mass']['ot']}, "
                                      f"SIR {numbers['mode_mass']['sir']}, exact {numbers['mode_mass']['exact']}")
    return numbers


# ---- dynamic mode -----------------------------------------------------------------------

def build_filters(exp: FilterExperiment, names, seed: int) -> dict:
    """The filters ``names`` of this run's settings (otm.filtering.FILTERS), each refusing a model it cannot run."""
    out = {}
    for name in names:
        filt = FILTERS[name](exp.cfg, seed=seed, device=exp.device, compile=exp.compile)
        why = filt.supports(exp.model)
        if why:
            raise ConfigError(f"filter.filters: {name} cannot run on model.kind={exp.cfg.model.kind}: {why}")
        out[name] = filt
    return out


def simulate_runs(exp: FilterExperiment, sims: list[int]) -> Simulation:
    """The simulations ``sims``, each from its own generator, so one does not depend on which others run."""
    parts = [exp.model.simulate(1, exp.cfg.filter.steps, _generator(exp.seed, "truth", i)) for i in sims]
    cat = (lambda name: None if getattr(parts[0], name) is None else torch.cat([getattr(p, name) for p in parts]))
    return Simulation(truth=cat("truth"), inputs=cat("inputs"), obs_ticks=parts[0].obs_ticks,
                      observations=cat("observations"), prior_mean=cat("prior_mean"), prior_cov=cat("prior_cov"))


def simulate(exp: FilterExperiment, u_assumed: float | None, sims: list[int], stop: _StopFlag | None = None,
             desc: str = "") -> tuple[dict, list[dict], dict]:
    """Simulations ``sims`` side by side: (seconds per filter, one result per simulation, diagnostics).

    Every filter starts from the same prior particles and sees the same inputs and measurements;
    with ``u_assumed`` the filters are told that constant input instead of the model's. Each
    result holds the simulation's truth, inputs and measurements, every filter's point estimate
    at every tick and its squared errors (the model's ``errors``); the first also the particles
    the figures show.
    """
    sim = simulate_runs(exp, sims)
    seen = sim if u_assumed is None else sim.with_constant_input(u_assumed)
    tag = tuple(sims)
    filters = build_filters(exp, exp.cfg.filter.filters, _sub_seed(exp.seed, "networks", *tag))
    gens = {k: _generator(exp.seed, k, *tag) for k in filters}
    f = exp.cfg.filter
    reference = "exact" if "exact" in filters else None
    out = run_filters(exp.model, seen, filters, gens, prior_seed=_sub_seed(exp.seed, "particles", *tag),
                      stop=None if stop is None else (lambda: stop.signum), desc=desc or "filter",
                      reference=reference, reference_ticks=[t for t in f.ed_ticks if t <= sim.steps])
    results = []
    for i in range(len(sims)):
        res = {"truth": sim.truth[i], "inputs": None if seen.inputs is None else seen.inputs[i],
               "observations": sim.observations[i], "obs_ticks": sim.obs_ticks,
               "estimates": {k: v[i] for k, v in out.estimates.items()},
               "sq_errors": {k: {e: v[i] for e, v in errs.items()} for k, errs in out.sq_errors.items()}}
        if out.reference_ed:
            res["ed"] = {k: {int(t): float(v[i]) for t, v in ticks.items()} for k, ticks in out.reference_ed.items()}
            res["ed_floor"] = {k: {int(t): float(v[i]) for t, v in ticks.items()}
                               for k, ticks in out.reference_floor.items()}
        if i == 0:
            res["snapshots"] = out.snapshots
            res["snapshot_ticks"] = out.snapshot_ticks
        results.append(res)
    log.info("filters, %d simulations x %d ticks: %s", len(sims), sim.steps,
             ", ".join(f"{k} {v:.1f} s" for k, v in out.seconds.items()))
    return out.seconds, results, out.diagnostics


def _setups(f) -> dict:
    """setup name -> the constant input the filters are told (None: the model's own inputs)."""
    return dict(f.u_assumed) if f.u_assumed else {"default": None}


def _score(model, sims: list[dict]) -> dict:
    """Per-tick mean squared errors over the simulations and their time averages, per filter and error."""
    filters = list(sims[0]["sq_errors"])
    errors = list(sims[0]["sq_errors"][filters[0]])
    labels = model.error_labels
    mse = {k: {e: torch.stack([r["sq_errors"][k][e] for r in sims]).mean(0) for e in errors} for k in filters}
    key = errors[0]
    out = {"errors": errors,
           "mse": {k: mse[k][key].tolist() for k in filters},
           "mse_time_avg": {k: float(mse[k][key].mean()) for k in filters},
           "mse_time_avg_per_simulation": {k: [float(r["sq_errors"][k][key].mean()) for r in sims] for k in filters},
           "rmse": {k: {e: math.sqrt(float(mse[k][e].mean())) * labels.get(e, (e, "", 1.0))[2] for e in errors}
                    for k in filters}}
    a = out["mse_time_avg"]
    if "ot" in filters and "sir" in filters:
        out["ot_over_sir"] = a["ot"] / a["sir"] if a["sir"] > 0 else None
    if "exact" in filters:
        # the exact filter's MSE is the floor no filter beats in expectation
        out["excess_mse_time_avg"] = {k: a[k] - a["exact"] for k in filters if k != "exact"}
    if "ed" in sims[0]:
        def mean_over(key):
            return {k: {t: float(np.mean([r[key][k][t] for r in sims])) for t in ticks}
                    for k, ticks in sims[0][key].items()}
        ed, floor = mean_over("ed"), mean_over("ed_floor")
        out["energy_distance"] = {k: {str(t): v for t, v in ticks.items()} for k, ticks in ed.items()}
        out["ed_floor"] = {k: {str(t): v for t, v in ticks.items()} for k, ticks in floor.items()}
        out["ed_over_floor"] = {k: {str(t): v / floor[k][t] if floor[k][t] > 0 else None for t, v in ticks.items()}
                                for k, ticks in ed.items()}
    return out, mse


def rmse_table(numbers: dict, labels: dict) -> str:
    """Markdown: the root mean square error of every filter over all ticks and runs, one row per setup and filter."""
    setups = numbers["setups"]
    errors = next(iter(setups.values()))["errors"]
    head = [f"{labels.get(e, (e, '', 1))[0]} RMSE" + (f" ({labels[e][1]})" if labels.get(e, (e, ''))[1] else "")
            for e in errors]
    lines = ["| setup | filter | " + " | ".join(head) + " | time (s) |", "|---|---|" + "---|" * (len(errors) + 1)]
    for name, v in setups.items():
        secs = numbers.get("timing", {}).get("filter_s_per_setup", {}).get(name, {})
        for k, errs in v["rmse"].items():
            t = f"{secs[k]:.1f}" if k in secs else "–"
            lines.append(f"| {name} | {k} | " + " | ".join(f"{errs[e]:.4g}" for e in errors) + f" | {t} |")
    return "\n".join(lines) + (f"\n\n{numbers['simulations']} runs x {numbers['steps']} ticks, "
                               f"{numbers['particles']} particles, seed {numbers['seed']}.\n")


def run_dynamic(exp: FilterExperiment, run: RunDir, resume: bool = False) -> dict:
    """The sequential filters in ``run``: every setup of ``filter.u_assumed``, ``filter.simulations`` each."""
    cfg, f, mc, model = exp.cfg, exp.cfg.filter, exp.cfg.model, exp.model
    out_dir = run.path
    ckpt = run.checkpoint
    setups = _setups(f)
    # everything the finished simulations depend on; more simulations or other setups may be added
    schedule = {k: v for k, v in asdict(f).items() if k not in ("simulations", "u_assumed")}
    meta = {**exp.meta(), "seed": exp.seed, "model_config": asdict(mc), "filter": schedule,
            "optimizer": asdict(cfg.optimizer)}
    done: dict = {name: {} for name in setups}   # setup -> {sim index (str): results}
    diagnostics: dict = {}                       # setup -> what the filters gathered (SIR's ESS, ...)
    if resume:
        state = load_checkpoint(ckpt)
        check_compatible(state.get("meta", {}), meta, ckpt)
        if "dynamic" not in state:
            raise CheckpointError(f"{ckpt}: holds no dynamic-filter results")
        for name, sims in state["dynamic"].items():
            if name in done and state.get("u_assumed", {}).get(name) == setups[name]:
                done[name] = {k: v for k, v in sims.items() if int(k) < f.simulations}
                if name in state.get("diagnostics", {}) and len(done[name]) == len(sims):
                    diagnostics[name] = state["diagnostics"][name]
        log.info("resumed from %s: %s simulations done", ckpt, {k: len(v) for k, v in done.items()})

    def save():
        save_checkpoint(ckpt, {"meta": meta, "u_assumed": setups, "dynamic": done, "diagnostics": diagnostics})

    t0 = time.perf_counter()
    wall, filter_time = {}, {}
    with _catch_signals() as stop:
        for j, (name, u) in enumerate(setups.items()):
            todo = [sim for sim in range(f.simulations) if str(sim) not in done[name]]
            if not todo:
                continue
            log.info("setup %s%s: %d simulations side by side [%d/%d]", name,
                     "" if u is None else f" (the filters are told u={u:g})", len(todo), j + 1, len(setups))
            t_setup = time.perf_counter()
            try:
                seconds, results, diag = simulate(exp, u, todo, stop, desc=f"{name} [{j + 1}/{len(setups)}]")
            except TrainingInterrupted:
                save()  # the finished setups; this one starts again on resume
                raise
            wall[name] = time.perf_counter() - t_setup
            filter_time[name] = seconds
            diagnostics[name] = diag
            for sim, res in zip(todo, results):
                done[name][str(sim)] = res
            save()
    wall_total = time.perf_counter() - t0

    numbers: dict = {"model": mc.name, "kind": mc.kind, "manifold": exp.manifold.name, "steps": f.steps,
                     "particles": f.particles, "simulations": f.simulations, "filters": list(f.filters),
                     "noise_std": model.noise_std, "seed": exp.seed,
                     **{k: getattr(mc, k) for k in type(model).settings_keys}, "params": dict(mc.params),
                     "iterations_first": f.iterations_first, "iterations": cfg.optimizer.iterations,
                     "lr_warm": f.lr_warm, "warm_start": f.warm_start, "obs_per_particle": f.obs_per_particle,
                     "wall_time_s": wall_total, "setups": {}}
    arrays: dict = {}
    rms_per_tick: dict = {}
    for name, u in setups.items():
        sims = [done[name][str(i)] for i in range(f.simulations)]
        scored, mse = _score(model, sims)
        numbers["setups"][name] = {"u_assumed": u, **scored}
        if name in diagnostics:
            numbers["setups"][name]["diagnostics"] = diagnostics[name]
        labels = model.error_labels
        rms_per_tick[name] = {k: {e: np.sqrt(_native(v)) * labels.get(e, (e, "", 1.0))[2] for e, v in errs.items()}
                              for k, errs in mse.items()}
        first = sims[0]
        snaps = first["snapshots"]
        obs0 = _native(first["observations"])
        arrays[f"{name}_true"] = _native(first["truth"])
        arrays[f"{name}_obs"] = obs0[:, 0] if obs0.shape[-1] == 1 else obs0
        arrays[f"{name}_snapshot_ticks"] = np.asarray(first["snapshot_ticks"])
        for k in f.filters:
            arrays[f"{name}_{k}"] = _native(snaps[k])
            arrays[f"{name}_mse_{k}"] = _native(mse[k][scored["errors"][0]])
            arrays[f"{name}_estimate_{k}"] = np.stack([_native(r["estimates"][k]) for r in sims]).astype(np.float32)
        # everything an outside script needs to rescore every run
        arrays[f"{name}_truth_all"] = np.stack([_native(r["truth"]) for r in sims])
        if first["inputs"] is not None:
            arrays[f"{name}_inputs"] = np.stack([_native(r["inputs"]) for r in sims]).astype(np.float32)
        arrays[f"{name}_observations"] = np.stack([_native(r["observations"]) for r in sims])
        arrays[f"{name}_obs_ticks"] = _native(first["obs_ticks"])
    arrays["time"] = np.arange(f.steps + 1)
    numbers["key_metric"] = float(np.mean([v["mse_time_avg"][f.filters[0]] for v in numbers["setups"].values()]))
    if filter_time:  # this session's seconds: each setup's wall time, each filter's predict and update calls
        numbers["timing"] = {"setup_wall_s": wall, "filter_s_per_setup": filter_time, "compiled": exp.compile}
        numbers["filter_time_s"] = {k: sum(v[k] for v in filter_time.values()) for k in f.filters}
    np.savez(out_dir / "trajectories.npz", **arrays)
    (out_dir / "rmse.md").write_text(rmse_table(numbers, model.error_labels))

    from otm.plots import filtering as fplots

    title = cfg.title or mc.name
    fplots.plot_errors(out_dir, np.arange(1, f.steps + 1), rms_per_tick, model.error_labels, title)
    fplots.sequence_figures(model, out_dir, arrays, numbers["setups"], title)
    for name, v in numbers["setups"].items():
        log.info("setup %s: root mean square errors %s", name,
                 "; ".join(f"{k.upper()} " + ", ".join(f"{e} {r:.4g}" for e, r in errs.items())
                           for k, errs in v["rmse"].items()))
    return numbers


def run_filter(settings: FilterConfig, run: RunDir, resume: bool = False) -> dict:
    """Run (or resume) the configured filtering example in ``run``; returns the metrics (the caller writes them)."""
    exp = FilterExperiment(settings)
    run.path.mkdir(parents=True, exist_ok=True)
    if settings.threads:
        torch.set_num_threads(settings.threads)
    if settings.dynamic:
        return run_dynamic(exp, run, resume)
    return run_static(exp, run, resume)
