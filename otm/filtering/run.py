"""`otm filter`: the paper's filtering examples (Sec. IV) from a config, with outputs and checkpoints.

Static mode (models s1_static, se2_static, so3_static, linear_gaussian): one observation y
(``model.y`` or simulated from a true state drawn from the prior), the conditional map
T(x, y) = exp_x(-U(x, y)) trained on joint samples (eq. max-min-OT-FPF) and applied at y to
prior particles, SIR on the same particles, and an exact reference posterior.

Dynamic mode (model s1_dynamic): the sequential OT filter of Al-Jarrah et al. (2023) next to
EnKF and SIR on the same simulated truths and observations, with the MSE of f(theta) = d(theta, 0)
against time averaged over ``filter.simulations`` runs, for each setup of ``filter.u_assumed``.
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
from tqdm.auto import tqdm

from otm.filtering.conditional import ConditionalMap, joint_training_data
from otm.filtering.enkf import enkf_update_manifold
from otm.filtering.exact import (_orthonormal_frame, _rotations_from_column, grid_posterior_s1,
                                 grid_posterior_se2, sample_posterior_so3)
from otm.filtering.models import (CircleDynamics, CircleRangeSensor, LinearGaussian, PoseRangeSensor,
                                  RotationSensor)
from otm.filtering.sir import sir_update
from otm.manifolds import build_manifold
from otm.manifolds.circle import TWO_PI, angle_diff, wrap_angle
from otm.metrics import energy_distance, noise_floor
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


def _matrix(value, key: str, shape: tuple[int | None, int | None]) -> torch.Tensor:
    ok = isinstance(value, (list, tuple)) and len(value) > 0 and all(
        isinstance(r, (list, tuple)) and len(r) == len(value[0]) and all(_number(v) for v in r) for r in value)
    require(ok, key, value, "must be a matrix: a list of equally long lists of numbers")
    t = torch.tensor(value, dtype=torch.float64)
    for i, s in enumerate(shape):
        require(s is None or t.shape[i] == s, key, value, f"must have shape ({shape[0]}, {shape[1]})")
    return t


def build_sensor(cfg: FilterConfig, dim: int):
    """The observation model of ``cfg.model`` (its keys checked against the manifold's dimension)."""
    mc = cfg.model
    if mc.sensor == "circle_range":
        return CircleRangeSensor(ell=float(mc.ell), noise_std=float(mc.noise_std))
    if mc.sensor == "pose_range":
        return PoseRangeSensor(noise_std=float(mc.noise_std), x_low=float(mc.x_low), x_high=float(mc.x_high))
    if mc.sensor == "rotation":
        return RotationSensor(noise_std=float(mc.noise_std))
    m0 = mc.m0
    require(isinstance(m0, (list, tuple)) and len(m0) == dim and all(_number(v) for v in m0), "model.m0", m0,
            f"must be a list of {dim} numbers (manifold.dim={dim})")
    p0 = _matrix(mc.P0, "model.P0", (dim, dim))
    require(bool(torch.allclose(p0, p0.T)) and bool((torch.linalg.eigvalsh(p0) > 0).all()), "model.P0",
            mc.P0, "must be symmetric positive definite")
    h = _matrix(mc.H, "model.H", (None, dim))
    return LinearGaussian(m0=list(m0), P0=p0.tolist(), H=h.tolist(), noise_std=float(mc.noise_std))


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


def _log_evidence(model, y: torch.Tensor, x: torch.Tensor) -> float:
    """Monte-Carlo log p(y) = log mean_i p(y | x_i) over the particles x (float64)."""
    ll = model.log_likelihood(y.double(), x).double()
    return float(torch.logsumexp(ll, 0) - math.log(ll.numel()))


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
    sim_ev = torch.tensor([_log_evidence(model, yj, x) for yj in sims], dtype=torch.float64)
    ev = _log_evidence(model, torch.as_tensor(y).detach().cpu(), x)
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
        self.model = build_sensor(settings, getattr(self.manifold, "dim", 1))
        self.y = _observation_setting(settings.model.y, self.model.obs_dim)
        self.opt = settings.optimizer
        f = settings.filter
        # the trainings of one process share the compiled steps: a dynamic run counts all its steps
        later = self.opt.iterations if f.warm_start else f.iterations_first
        total = f.iterations_first + (f.steps - 1) * later if settings.dynamic else self.opt.iterations
        self.compile = resolve_compile(settings.compile, total)
        check_memory(self.memory_needs())

    def memory_needs(self) -> list[tuple[str, object, float]]:
        """(key, value, bytes) of the large allocations: training pairs, particles, the exact reference."""
        cfg, f = self.cfg, self.cfg.filter
        pair = 8 * (max(1, math.prod(self.manifold.point_shape)) + self.model.obs_dim)  # float64 bytes
        if cfg.dynamic:
            # every simulation's particles with obs_per_particle observations each, and the trajectories
            train = f.simulations * f.particles * f.obs_per_particle * pair * 4
            return [("filter.particles", f.particles, train + 3 * f.simulations * (f.steps + 1) * f.particles * pair)]
        # the exact reference: as many points as the product of its sizes (a grid, or weighted proposals)
        exact_points = math.prod(cfg.model.exact.values()) if cfg.model.exact else 0
        return [("data.n_train", cfg.data.n_train, 4 * cfg.data.n_train * pair),
                ("filter.particles", f.particles, 4 * f.particles * pair * (2 * cfg.eval.repeats + 2)),
                ("model.exact", "{" + ", ".join(f"{k}: {v}" for k, v in cfg.model.exact.items()) + "}",
                 6 * exact_points * pair)]

    def networks(self, seed: int, runs: int = 1):
        """Fresh seeded conditional networks (phi, U) on the device, ``runs`` of them stacked."""
        return build_networks(self.manifold, self.cfg.network, seed, self.device, cond_dim=self.model.obs_dim,
                              runs=runs)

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


def _weighted_resampler(points: torch.Tensor, weights: torch.Tensor, jitter=None):
    """sample(k, generator) -> k draws of sum_i w_i delta_{p_i}, optionally spread over each grid cell."""
    w = weights.double()

    def sample(k: int, g: torch.Generator | None = None) -> torch.Tensor:
        idx = torch.multinomial(w, k, replacement=True, generator=g)
        z = points[idx]
        return jitter(z, g) if jitter is not None else z

    return sample


def _s1_jitter(n_grid: int):
    def jitter(z, g):
        return wrap_angle(z + (torch.rand(z.shape, generator=g, dtype=z.dtype) - 0.5) * TWO_PI / n_grid)
    return jitter


def _se2_jitter(dx: float, ntheta: int):
    def jitter(z, g):
        u = torch.rand(z.shape[0], 2, generator=g, dtype=z.dtype) - 0.5
        return torch.stack([z[:, 0] + u[:, 0] * dx, z[:, 1], wrap_angle(z[:, 2] + u[:, 1] * TWO_PI / ntheta)], -1)
    return jitter


def consistent_rotations(y: torch.Tensor) -> torch.Tensor:
    """The two rotations with first column y[:3] / |y[:3]| and R22 as close to y[3] as possible: (2, 3, 3)."""
    y = torch.as_tensor(y, dtype=torch.float64).reshape(4)
    c1 = y[:3] / y[:3].norm().clamp_min(1e-12)
    e2, e3 = _orthonormal_frame(c1[None])
    amp = torch.sqrt(e2[:, 1] ** 2 + e3[:, 1] ** 2)
    psi0 = torch.atan2(e3[:, 1], e2[:, 1])
    delta = torch.acos((y[3] / amp.clamp_min(1e-12)).clamp(-1.0, 1.0))
    return _rotations_from_column(c1.expand(2, 3), torch.cat([psi0 + delta, psi0 - delta]))


def _mode_masses(manifold, x: torch.Tensor, modes: torch.Tensor, radius: float,
                 weights: torch.Tensor | None = None) -> list[float]:
    """Mass of the points nearest to each mode and within ``radius`` of it (geodesic distance)."""
    x = x.double()
    d = torch.stack([manifold.dist(x, modes[k].double().expand_as(x)) for k in range(modes.shape[0])], -1)
    near, k = d.min(-1)
    w = torch.full((x.shape[0],), 1.0 / x.shape[0], dtype=torch.float64) if weights is None else weights.double()
    return [float((w * ((k == j) & (near < radius))).sum()) for j in range(modes.shape[0])]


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
    """(points, weights, resampler, extra metrics) of the exact posterior."""
    model, ex, sensor = exp.model, exp.cfg.model.exact, exp.cfg.model.sensor
    n = exp.cfg.filter.particles
    if sensor == "circle_range":
        pts, w = grid_posterior_s1(model, y, ex["n_grid"])
        return pts, w, _weighted_resampler(pts, w, _s1_jitter(ex["n_grid"])), {}
    if sensor == "pose_range":
        pts, w = grid_posterior_se2(model, y, ex["nx"], ex["ntheta"], model.x_low, model.x_high)
        dx = (model.x_high - model.x_low) / ex["nx"]
        return pts, w, _weighted_resampler(pts, w, _se2_jitter(dx, ex["ntheta"])), {}
    if sensor == "rotation":
        pts, w, ess = sample_posterior_so3(model, y, ex["n"], _generator(exp.seed, "exact"))
        if ess < 20 * n:
            log.warning("SO(3) exact reference: ESS %.0f is small next to filter.particles=%d; raise model.exact.n",
                        ess, n)
        return pts, w, _weighted_resampler(pts, w), {"exact_ess": ess, "exact_proposals": ex["n"]}
    mean, cov = model.kalman_posterior(y)
    g = _generator(exp.seed, "exact")
    chol = torch.linalg.cholesky(cov)
    pts = mean + torch.randn(ex["n"], mean.numel(), generator=g, dtype=torch.float64) @ chol.T
    w = torch.full((ex["n"],), 1.0 / ex["n"], dtype=torch.float64)
    return pts, w, _weighted_resampler(pts, w), {"exact_mean": mean.tolist(), "exact_cov": cov.tolist()}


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


def run_static(exp: FilterExperiment, run: RunDir, resume: bool = False) -> dict:
    """The static example in ``run``: the conditional map, SIR and the exact posterior at one observation."""
    model, m, cfg = exp.model, exp.manifold, exp.cfg
    s, n, repeats = cfg.model, cfg.filter.particles, cfg.eval.repeats
    out_dir = run.path
    y, x_true = _observation(exp)
    prior = model.sample_prior(n, _generator(exp.seed, "particles"))
    # a reading no state explains gives a meaningless posterior: refuse it before training
    evidence = check_observation(model, y, prior, _generator(exp.seed, "evidence"), refuse=exp.y is not None)
    data = joint_training_data(model, cfg.data.n_train, _generator(exp.seed, "train"))

    phi, field = exp.networks(exp.seed)
    for net in (phi, field):
        net.standardise_condition(data.p_cond)
    trainer = Trainer(m, phi, field, exp.opt, seed=exp.seed, device=exp.device, compile=exp.compile)
    trainer.meta = exp.meta()
    ckpt = run.checkpoint
    if resume:
        restore_trainer(trainer, ckpt, map_location=exp.device)
        log.info("resumed from %s at iteration %d", ckpt, trainer.iteration)
    log.info("%s: y = %s%s; training the conditional map on %s, %d iterations", s.name,
             [round(v, 4) for v in y.tolist()], "" if x_true is None else f" (true state {x_true.tolist()})",
             m, exp.opt.iterations)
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

    def apply_map(trainer_) -> list[torch.Tensor]:
        cm = ConditionalMap.from_trainer(trainer_)
        return [cm.apply(p.to(exp.device), y.to(exp.device)).cpu() for p in priors]

    hist_path = run.file(HISTORY)
    monitored: list[dict] = []
    if resume and hist_path.exists():
        monitored = [h for h in json.loads(hist_path.read_text()).get("monitor", [])
                     if h["iteration"] <= trainer.iteration]

    def monitor(tr) -> None:
        _, ratio = ed_ratio(apply_map(tr))
        obj = tr.history.objective[-1] if tr.history.objective else None
        monitored.append({"iteration": tr.iteration, "objective": obj, "ed_ot_ratio": ratio})
        run.write_json(HISTORY, {"iteration": tr.history.iterations, "objective": tr.history.objective,
                                 "monitor": monitored})

    trainer.fit(exp.to_device(data), checkpoint_path=ckpt, checkpoint_every=cfg.checkpoint_every,
                monitor=monitor, monitor_every=cfg.eval.every)

    ots = apply_map(trainer)
    ot = ots[0]
    g_sir = _generator(exp.seed, "sir")
    sirs = [sir_update(model, p, y, g_sir) for p in priors]
    sir = sirs[0]

    numbers = {"model": s.name, "manifold": m.name, "y": y.tolist(),
               "x_true": None if x_true is None else x_true.tolist(), "particles": n, "eval_repeats": repeats}
    for key, pts in (("ot", ots), ("sir", sirs), ("prior", priors)):
        numbers[f"ed_{key}"], numbers[f"ed_{key}_ratio"] = ed_ratio(pts)
    numbers["ed_floor"] = floor
    numbers.update(extra)
    numbers.update(evidence)

    modes = None
    if s.sensor == "circle_range" and float(y[0]) > 0 and model.ell > 0:
        modes = model.consistent_angles(float(y[0])).double()
        numbers["consistent_angles"] = modes.tolist()
    elif s.sensor == "rotation":
        modes = consistent_rotations(y)
        numbers["consistent_rotations"] = modes.tolist()
    if modes is not None:
        r = cfg.eval.mode_radius
        numbers["mode_radius"] = r
        numbers["mode_mass"] = {"ot": _mode_masses(m, ot, modes, r), "sir": _mode_masses(m, sir, modes, r),
                                "exact": _mode_masses(m, exact, modes, r, exact_w)}
    if s.sensor == "linear_gaussian":
        for key, pts in (("ot", ot), ("sir", sir)):
            numbers[f"{key}_mean"] = pts.double().mean(0).tolist()
            numbers[f"{key}_cov"] = torch.atleast_2d(torch.cov(pts.double().T)).tolist()
    numbers.update({"train_wall_time_s": trainer.train_seconds, "iterations": trainer.iteration,
                    "compiled": trainer.compiled,
                    "final_objective": trainer.history.objective[-1] if trainer.history.objective else None,
                    "seed": exp.seed, "key_metric": numbers["ed_ot_ratio"]})
    numbers["stability"] = _stability(monitored)

    arrays = {"prior": _native(prior), "ot": _native(ot), "sir": _native(sir), "exact": _native(exact),
              "exact_weights": _native(exact_w), "y": _native(y)}
    if x_true is not None:
        arrays["x_true"] = _native(x_true)
    np.savez(out_dir / "posterior.npz", **arrays)
    run.write_json(HISTORY, {"iteration": trainer.history.iterations, "objective": trainer.history.objective,
                             "monitor": monitored})

    from otm.plots import filtering as fplots

    if s.sensor == "circle_range":
        fplots.plot_s1_static(out_dir, model.ell, arrays, modes, s.exact["n_grid"], title=cfg.title or "S1")
    elif s.sensor == "pose_range":
        h_true = None if x_true is None else float(model.h(x_true[None])[0, 0])
        fplots.plot_se2_static(out_dir, arrays, _native(model.h(prior)[:, 0]), _native(model.h(ot)[:, 0]), h_true,
                               title=cfg.title or "SE(2)")
    elif s.sensor == "rotation":
        fplots.plot_so3_static(out_dir, arrays, _native(modes), [tuple(ij) for ij in s.plot_components or [(1, 1), (1, 2), (2, 1)]],
                               title=cfg.title or "SO(3)")
    elif s.sensor == "linear_gaussian" and m.dim == 1:
        fplots.plot_linear_gaussian(out_dir, arrays, extra["exact_mean"][0], extra["exact_cov"][0][0],
                                    title=cfg.title or "R^1")
    log.info("energy distance / floor to the exact posterior: OT %.2f, SIR %.2f (prior %.2f)%s",
             numbers["ed_ot_ratio"], numbers["ed_sir_ratio"], numbers["ed_prior_ratio"],
             "" if modes is None else f"; mode masses OT {numbers['mode_mass']['ot']}, "
                                      f"SIR {numbers['mode_mass']['sir']}, exact {numbers['mode_mass']['exact']}")
    return numbers


# ---- dynamic mode -----------------------------------------------------------------------

FILTERS = ("ot", "enkf", "sir")


def _f_origin(theta: torch.Tensor) -> torch.Tensor:
    """f(theta) = d_S1(theta, 0)."""
    return angle_diff(theta.double(), torch.zeros((), dtype=torch.float64)).abs()


def _train_step(exp: FilterExperiment, phi, field, x: torch.Tensor, iterations: int, seed: int,
                fresh: bool = False):
    """Train the conditional maps of all simulations on their particles x (K, n) and simulated observations.

    Returns the trainer. Fresh networks take their observation scaling from these observations;
    warm-started ones keep theirs.
    """
    g = torch.Generator().manual_seed(seed)
    # each particle with obs_per_particle independent observations: with one, phi can fit the
    # particular noise draws of the 1000 pairs and the map over-contracts the particles
    x = x.repeat(1, exp.cfg.filter.obs_per_particle)
    y = exp.model.observe(x, g)
    if fresh:
        for net in (phi, field):
            net.standardise_condition(y.to(exp.device))
    perm = torch.argsort(torch.rand(x.shape[:2], generator=g), dim=1)  # one permutation per simulation
    q_cond = torch.gather(y, 1, perm.unsqueeze(-1).expand_as(y))
    data = exp.to_device(TrainData(p=x, q=x, p_cond=y, q_cond=q_cond))
    opt = replace(exp.opt, iterations=iterations)
    if not fresh:
        # a fresh Adam's first steps move every weight by ~lr whatever its gradient; at the first
        # step's lr that shakes a fitted map more than one step's new observation moves it
        lr = exp.cfg.filter.lr_warm
        opt = replace(opt, lr=lr, lr_final=min(opt.lr_final, lr))
    trainer = Trainer(exp.manifold, phi, field, opt, seed=seed, device=exp.device, compile=exp.compile)
    trainer.fit(data, progress=False)
    return trainer


@contextmanager
def _quiet(name: str):
    """Raise a logger to WARNING for the duration (the trainer's per-fit line, once per step, is noise here)."""
    logger = logging.getLogger(name)
    old = logger.level
    logger.setLevel(logging.WARNING)
    try:
        yield
    finally:
        logger.setLevel(old)


def simulate(exp: FilterExperiment, u_assumed: float, sims: list[int], stop: _StopFlag | None = None,
             desc: str = "") -> tuple[dict, list[dict]]:
    """Simulations ``sims`` side by side: (seconds per filter, one result per simulation).

    Each result holds the truth, the observations, the filters' particles (steps + 1, n) and
    their squared errors (steps,).

    Every filter starts from the same prior particles and sees the same observations; the truth
    moves with ``model.u_true``, the filters propagate with ``u_assumed``. Truths, particles, EnKF
    and SIR draw from per-simulation generators, so they do not depend on which simulations run
    together. The OT filter trains the conditional maps of all the simulations at every step as
    one stacked network (each simulation its own weights, on its own particles paired with
    simulated observations), warm-started from the previous step (``filter.warm_start``), and
    applies each at its simulation's real observation.
    """
    model, f, mc = exp.model, exp.cfg.filter, exp.cfg.model
    k_sims = len(sims)
    truth, obs, theta0 = [], [], []
    for sim in sims:
        gt = _generator(exp.seed, "truth", sim)
        th0 = float(model.sample_prior(1, gt)[0])
        tr, ob = CircleDynamics(mc.u_true, mc.process_std).simulate(th0, f.steps, model, gt)
        truth.append(tr)
        obs.append(ob)
        theta0.append(th0)
    truth, obs = torch.stack(truth), torch.stack(obs)  # (K, steps), (K, steps, m)
    filt = CircleDynamics(u_assumed, mc.process_std)
    x0 = torch.stack([model.sample_prior(f.particles, _generator(exp.seed, "particles", sim)) for sim in sims])
    x = {k: x0.clone() for k in FILTERS}
    gens = {k: [_generator(exp.seed, k, sim) for sim in sims] for k in FILTERS}
    traj = {k: [x0.clone()] for k in FILTERS}
    sq_err = {k: torch.zeros(k_sims, f.steps, dtype=torch.float64) for k in FILTERS}
    f_true = _f_origin(truth)
    phi = field = None
    tag = tuple(sims)
    seconds = dict.fromkeys(FILTERS, 0.0)  # analysis-step time of each filter, all simulations
    with _quiet("otm.transport.trainer"):
        for t in tqdm(range(f.steps), desc=desc or "filter", unit="step", dynamic_ncols=True, leave=False):
            for k in FILTERS:
                x[k] = torch.stack([filt.propagate(x[k][i], gens[k][i]) for i in range(k_sims)])
            t0 = time.perf_counter()
            fresh = phi is None or not f.warm_start
            if fresh:
                phi, field = exp.networks(_sub_seed(exp.seed, "networks", *tag, t), runs=k_sims)
            iters = f.iterations_first if fresh else exp.opt.iterations
            trainer = _train_step(exp, phi, field, x["ot"], iters, _sub_seed(exp.seed, "train", *tag, t), fresh)
            x["ot"] = ConditionalMap.from_trainer(trainer).apply(x["ot"].to(exp.device),
                                                                 obs[:, t].to(exp.device)).cpu()
            t1 = time.perf_counter()
            x["enkf"] = torch.stack([enkf_update_manifold(model, x["enkf"][i], obs[i, t], gens["enkf"][i])
                                     for i in range(k_sims)])
            t2 = time.perf_counter()
            x["sir"] = torch.stack([sir_update(model, x["sir"][i], obs[i, t], gens["sir"][i])
                                    for i in range(k_sims)])
            t3 = time.perf_counter()
            for k, dt in zip(FILTERS, (t1 - t0, t2 - t1, t3 - t2)):
                seconds[k] += dt
            for k in FILTERS:
                traj[k].append(x[k].clone())
                sq_err[k][:, t] = (_f_origin(x[k]).mean(-1) - f_true[:, t]) ** 2
            log.debug("step %d: squared errors averaged over simulations %s", t,
                      {k: round(float(sq_err[k][:, t].mean()), 5) for k in FILTERS})
            if stop is not None and stop.signum is not None:
                raise TrainingInterrupted(t, stop.signum)
    traj = {k: torch.stack(v, dim=1) for k, v in traj.items()}  # (K, steps + 1, n)
    log.info("analysis steps, %d simulations x %d steps: %s", k_sims, f.steps,
             ", ".join(f"{k} {v:.1f} s" for k, v in seconds.items()))
    results = [{"truth": torch.cat([torch.tensor([theta0[i]]), truth[i]]), "obs": obs[i, :, 0],
                **{f"traj_{k}": traj[k][i] for k in FILTERS},
                **{f"sq_err_{k}": sq_err[k][i] for k in FILTERS}} for i in range(k_sims)]
    return seconds, results


def run_dynamic(exp: FilterExperiment, run: RunDir, resume: bool = False) -> dict:
    """The sequential filters in ``run``: every setup of ``filter.u_assumed``, ``filter.simulations`` each."""
    cfg, f, mc = exp.cfg, exp.cfg.filter, exp.cfg.model
    out_dir = run.path
    ckpt = run.checkpoint
    # everything the finished simulations depend on; more simulations or other setups may be added
    schedule = {k: v for k, v in asdict(f).items() if k not in ("simulations", "u_assumed")}
    meta = {**exp.meta(), "seed": exp.seed, "model_config": asdict(mc), "filter": schedule,
            "optimizer": asdict(cfg.optimizer)}
    done: dict = {name: {} for name in f.u_assumed}   # setup -> {sim index (str): results}
    if resume:
        state = load_checkpoint(ckpt)
        check_compatible(state.get("meta", {}), meta, ckpt)
        if "dynamic" not in state:
            raise CheckpointError(f"{ckpt}: holds no dynamic-filter results")
        for name, sims in state["dynamic"].items():
            if name in done and state.get("u_assumed", {}).get(name) == f.u_assumed[name]:
                done[name] = {k: v for k, v in sims.items() if int(k) < f.simulations}
        log.info("resumed from %s: %s simulations done", ckpt, {k: len(v) for k, v in done.items()})

    def save():
        save_checkpoint(ckpt, {"meta": meta, "u_assumed": dict(f.u_assumed), "dynamic": done})

    t0 = time.perf_counter()
    wall: dict = {}
    filter_time: dict = {}
    with _catch_signals() as stop:
        for j, (name, u) in enumerate(f.u_assumed.items()):
            todo = [sim for sim in range(f.simulations) if str(sim) not in done[name]]
            if not todo:
                continue
            log.info("setup %s (u_assumed=%g, u_true=%g): %d simulations side by side [%d/%d]", name, u,
                     mc.u_true, len(todo), j + 1, len(f.u_assumed))
            t_setup = time.perf_counter()
            try:
                seconds, results = simulate(exp, u, todo, stop, desc=f"{name} [{j + 1}/{len(f.u_assumed)}]")
            except TrainingInterrupted:
                save()  # the finished setups; this one starts again on resume
                raise
            wall[name] = time.perf_counter() - t_setup
            filter_time[name] = seconds
            for sim, res in zip(todo, results):
                # sim 0 keeps its trajectories for the figure; the others only their errors
                done[name][str(sim)] = res if sim == 0 else {k: v for k, v in res.items() if k.startswith("sq_err")}
            save()
    wall_total = time.perf_counter() - t0

    numbers: dict = {"model": mc.name, "manifold": exp.manifold.name, "steps": f.steps, "particles": f.particles,
                     "simulations": f.simulations, "u_true": mc.u_true, "process_std": mc.process_std,
                     "noise_std": exp.model.noise_std, "ell": exp.model.ell, "seed": exp.seed,
                     "iterations_first": f.iterations_first, "iterations": cfg.optimizer.iterations,
                     "lr_warm": f.lr_warm, "warm_start": f.warm_start, "wall_time_s": wall_total, "setups": {}}
    arrays: dict = {"time": np.arange(f.steps + 1)}
    for name, u in f.u_assumed.items():
        sims = [done[name][str(i)] for i in range(f.simulations)]
        mse = {k: torch.stack([r[f"sq_err_{k}"] for r in sims]).mean(0) for k in FILTERS}
        per_sim = {k: [float(r[f"sq_err_{k}"].mean()) for r in sims] for k in FILTERS}
        numbers["setups"][name] = {"u_assumed": u, "mse": {k: v.tolist() for k, v in mse.items()},
                                   "mse_time_avg": {k: float(v.mean()) for k, v in mse.items()},
                                   "mse_time_avg_per_simulation": per_sim}
        avg = numbers["setups"][name]["mse_time_avg"]
        numbers["setups"][name]["ot_over_sir"] = avg["ot"] / avg["sir"] if avg["sir"] > 0 else None
        first = sims[0]
        arrays[f"{name}_true"] = _native(first["truth"])
        arrays[f"{name}_obs"] = _native(first["obs"])
        for k in FILTERS:
            arrays[f"{name}_{k}"] = _native(first[f"traj_{k}"])
            arrays[f"{name}_mse_{k}"] = _native(mse[k])
    numbers["key_metric"] = float(np.mean([v["mse_time_avg"]["ot"] for v in numbers["setups"].values()]))
    if filter_time:  # this session's seconds: each setup's wall time, each filter's analysis steps
        numbers["timing"] = {"setup_wall_s": wall, "filter_s_per_setup": filter_time, "compiled": exp.compile}
        numbers["filter_time_s"] = {k: sum(v[k] for v in filter_time.values()) for k in FILTERS}
    np.savez(out_dir / "trajectories.npz", **arrays)

    from otm.plots import filtering as fplots

    fplots.plot_dynamic(out_dir, arrays, list(f.u_assumed), dict(f.u_assumed), mc.u_true,
                        title=cfg.title or "S1 dynamic")
    for name, v in numbers["setups"].items():
        log.info("setup %s: time-averaged MSE of d(theta, 0): OT %.4f, EnKF %.4f, SIR %.4f", name,
                 v["mse_time_avg"]["ot"], v["mse_time_avg"]["enkf"], v["mse_time_avg"]["sir"])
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
