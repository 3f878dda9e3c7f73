"""One `otm filter` run, built and checked before any work: its model, observation, filters and memory.

:class:`FilterSetup` types the model's keys by its kind, builds the model, checks the observation
setting, builds the filters of a dynamic run (each refusing a model it cannot run) and refuses what
would not fit in memory, all before a run folder holds anything. :mod:`otm.filtering.static` and
:mod:`otm.filtering.dynamic` then run it.
"""

from __future__ import annotations

import logging
import math
import zlib
from dataclasses import asdict, replace

import numpy as np
import torch

from otm.checks import ConfigError, is_number, require
from otm.filtering.filters import build_filters
from otm.filtering.sequential import SNAPSHOT_POINTS
from otm.filtering.state_space import StateSpaceModel, build_model, has_likelihood, model_settings
from otm.networks import build_networks
from otm.resources import check_memory
from otm.settings import FilterConfig, resolve_device
from otm.transport.compiled import resolve_compile
from otm.transport.trainer import TrainData

log = logging.getLogger(__name__)

def sub_seed(seed: int, *tags) -> int:
    """A deterministic 63-bit seed for one stream (truth, particles, training, ...) of one run."""
    words = [int(seed) & 0xFFFFFFFF] + [t if isinstance(t, int) else zlib.crc32(t.encode()) for t in tags]
    return int(np.random.SeedSequence(words).generate_state(2, np.uint64)[0] >> np.uint64(1))


def generator(seed: int, *tags) -> torch.Generator:
    """A CPU generator seeded with :func:`sub_seed`."""
    return torch.Generator().manual_seed(sub_seed(seed, *tags))


def observation_setting(y, m: int) -> torch.Tensor | None:
    """model.y as a tensor (m,), checked against the sensor's observation dimension."""
    if y is None:
        return None
    if is_number(y) and m == 1:
        y = [y]
    require(isinstance(y, (list, tuple)) and all(is_number(v) for v in y), "model.y", y,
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


def log_evidence(model, y: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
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
    sim_ev = log_evidence(model, sims, x)                                  # (readings,)
    ev = float(log_evidence(model, torch.as_tensor(y).detach().cpu(), x))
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


def observation(setup: "FilterSetup"):
    """(y (m,), x_true (point) or None): model.y, or an observation of a true state drawn from the prior."""
    if setup.y is not None:
        return setup.y, None
    g = generator(setup.seed, "truth")
    x_true = setup.model.sample_prior(1, g)
    return setup.model.observe(x_true, g)[0], x_true[0]


#: prior draws a model's methods are tried on when a run starts
PROBE_POINTS = 64


def _probe(kind: str, what: str, out, shape: tuple, finite: bool = True) -> torch.Tensor:
    """``out`` as a tensor of ``shape``, else ConfigError naming the method, the shape expected and returned."""
    if not isinstance(out, torch.Tensor):
        raise ConfigError(f"model.kind={kind}: {what} returned {type(out).__name__}, expected a tensor of shape "
                          f"{tuple(shape)}")
    if tuple(out.shape) != tuple(shape):
        raise ConfigError(f"model.kind={kind}: {what} returned shape {tuple(out.shape)}, expected {tuple(shape)}")
    if finite and out.is_floating_point() and not bool(torch.isfinite(out).all()):
        bad = int((~torch.isfinite(out)).reshape(out.shape[0], -1).any(-1).sum()) if out.dim() else 1
        raise ConfigError(f"model.kind={kind}: {what} returned nan or inf for {bad} of {out.shape[0] if out.dim() else 1} "
                          f"inputs")
    return out


def _call(kind: str, what: str, fn, *args):
    """fn(*args), with an exception turned into ConfigError naming the method (the model's own code)."""
    try:
        return fn(*args)
    except ConfigError:
        raise
    except Exception as e:  # noqa: BLE001 - whatever a user's method raises, name the method
        first = str(e).strip().splitlines()[0] if str(e).strip() else ""
        raise ConfigError(f"model.kind={kind}: {what} raised {type(e).__name__}: {first}") from e


def check_model(model: StateSpaceModel, kind: str, dynamic: bool) -> None:
    """Try the model's methods once on a few prior draws, before any work: each must return the shape the
    filters expect, with finite values; a mistake is one ConfigError naming the method and the shapes."""
    g = torch.Generator().manual_seed(0)
    n, m, shape = PROBE_POINTS, model.obs_dim, tuple(model.manifold.point_shape)
    name = type(model).__name__
    pts = f"points of shape {(n, *shape)}"
    what = f"{name}.sample_prior({n})"
    x = _probe(kind, what, _call(kind, what, model.sample_prior, n, g), (n, *shape))
    reason = model.manifold.validate_points(x.detach().cpu())
    if reason is not None:
        raise ConfigError(f"model.kind={kind}: {name}.sample_prior({n}) returned points off the manifold: {reason}")
    if type(model).h is not StateSpaceModel.h:
        what = f"{name}.h({pts}) (obs_dim={m})"
        _probe(kind, what, _call(kind, what, model.h, x), (n, m))
    what = f"{name}.observe({pts}) (obs_dim={m})"
    y = _probe(kind, what, _call(kind, what, model.observe, x, g), (n, m))
    if has_likelihood(model):
        what = f"{name}.log_likelihood(y of shape (1, {m}), x of shape {(1, n, *shape)})"
        ll = _probe(kind, what, _call(kind, what, model.log_likelihood, y[:1], x[None]), (1, n), finite=False)
        if bool(torch.isnan(ll).any()):
            raise ConfigError(f"model.kind={kind}: {what} returned nan")
    if not dynamic:
        return
    xs = torch.stack([x, x])
    u = torch.zeros(2, model.input_dim) if model.input_dim else None
    what = (f"{name}.propagate(points of shape {(2, n, *shape)}, inputs of shape "
            f"{None if u is None else (2, model.input_dim)})")
    _probe(kind, what, _call(kind, what, model.propagate, xs, u, g), (2, n, *shape))
    what = f"{name}.simulate(2, 3)"
    sim = _call(kind, what, model.simulate, 2, 3, g)
    _probe(kind, f"{what}.truth", sim.truth, (2, 4, *shape))
    ticks = sim.obs_ticks
    if not (isinstance(ticks, torch.Tensor) and ticks.dim() == 1 and bool(((ticks >= 1) & (ticks <= 3)).all())):
        raise ConfigError(f"model.kind={kind}: {what}.obs_ticks must be ticks in 1..3, got {ticks!r}")
    _probe(kind, f"{what}.observations", sim.observations, (2, len(ticks), m))
    if sim.inputs is not None:
        _probe(kind, f"{what}.inputs (input_dim={model.input_dim})", sim.inputs, (2, 3, model.input_dim))
    what = f"{name}.filter_prior(a simulation of 2 runs, {n})"
    _probe(kind, what, _call(kind, what, model.filter_prior, sim, n, g), (2, n, *shape))


class FilterSetup:
    """The model, device, observation and (dynamic mode) filters of one `otm filter` run.

    ``settings.model`` may be a mapping (a model whose YAML brings no schema): it is typed by its
    kind here, and the whole config checked again.
    """

    def __init__(self, settings: FilterConfig):
        settings = replace(settings, model=model_settings(settings.model)).check()
        self.settings = settings
        self.seed = settings.seed
        self.device = torch.device(resolve_device(settings.device))
        self.model = build_model(settings.model)
        self.manifold = self.model.manifold
        if settings.dynamic:
            require(self.model.is_dynamic(), "model.mode", settings.model.mode,
                    f"model.kind={settings.model.kind} defines no dynamics ({type(self.model).__name__} has no "
                    f"propagate and simulate): use model.mode=static")
        check_model(self.model, settings.model.kind, settings.dynamic)
        self.y = observation_setting(settings.model.y, self.model.obs_dim)
        self.opt = settings.optimizer
        f = settings.filter
        # the trainings of one process share the compiled steps: a dynamic run counts those of all its
        # updates (the OT filter trains at the first and at every train_every-th after it)
        if settings.dynamic:
            later = self.opt.iterations if f.warm_start else f.iterations_first
            trainings = math.ceil(self.updates_per_run() / f.train_every)
            total = f.iterations_first + max(trainings - 1, 0) * later
        else:
            total = self.opt.iterations * f.stages
        self.compile = resolve_compile(settings.compile, total)
        if settings.dynamic:
            built = self.filters(0)   # a filter that cannot run this model: refused at start-up
        else:
            built = {}
            self.evidence = self.check_static()
        check_memory(self.memory_needs(built))

    def check_static(self) -> dict:
        """Static mode, before any work: tempering needs Gaussian noise, the model an exact reference, and
        the observation must be one the prior explains (refused when ``model.y`` is given, a warning for
        a simulated one). Returns the observation's evidence numbers."""
        f, model, kind = self.settings.filter, self.model, self.settings.model.kind
        if f.stages > 1:
            require(model.noise_std is not None, "filter.stages", f.stages,
                    f"1 for model.kind={kind}: tempering needs additive Gaussian observation "
                    f"noise (the model has no noise_std)")
        if type(model).reference_posterior is StateSpaceModel.reference_posterior:
            raise ConfigError(f"model.kind={kind}: has no exact reference posterior (reference_posterior), which "
                              f"the static mode scores against; use model.mode=dynamic")
        y, _ = observation(self)
        prior = model.sample_prior(f.particles, generator(self.seed, "particles"))
        return check_observation(model, y, prior, generator(self.seed, "evidence"), refuse=self.y is not None)

    def updates_per_run(self) -> int:
        """The measurements of one run of ``filter.steps`` ticks (the model's schedule, from one simulated run)."""
        sim = self.model.simulate(1, self.settings.filter.steps, torch.Generator().manual_seed(0))
        return len(sim.obs_ticks)

    def filters(self, seed: int) -> dict:
        """The filters of ``filter.filters``, each refusing (ConfigError) a model it cannot run."""
        cfg = self.settings
        out = build_filters(cfg.filter.filters, particles=cfg.filter.particles, filter=cfg.filter,
                            network=cfg.network, optimizer=cfg.optimizer, exact=cfg.model.exact, seed=seed,
                            device=self.device, compile=self.compile)
        for name, filt in out.items():
            why = filt.supports(self.model)
            if why:
                raise ConfigError(f"filter.filters: {name} cannot run on model.kind={cfg.model.kind}: {why}")
        return out

    def memory_needs(self, filters: dict) -> list[tuple[str, object, float]]:
        """(key, value, bytes) of what the run holds at once: each of the ``filters``' own (dynamic), or
        the training pairs, particles and exact reference (static)."""
        cfg, f = self.settings, self.settings.filter
        pair = 8 * (max(1, math.prod(self.manifold.point_shape)) + self.model.obs_dim)  # float64 bytes
        if cfg.dynamic:
            # what each filter holds for all simulations side by side, the records of every tick, and
            # the energy distances (their draws and one run's pairs)
            k, ticks = f.simulations, f.steps + 1
            needs = [n for filt in filters.values() for n in filt.memory_needs(self.model, k)]
            point = 8 * max(1, math.prod(self.manifold.point_shape))
            # every tick's estimate and errors of each run, and (at most) run 0's particles at every tick
            records = len(f.filters) * ticks * (k * (point + 8 * 4) + min(f.particles, SNAPSHOT_POINTS) * point)
            ed_n = min(f.particles, cfg.eval.ed_particles)
            evaluation = k * ed_n * pair * 4 + 8 * ed_n * ed_n * 2 if "exact" in f.filters else 0
            return [*needs, ("filter.steps", f.steps, records), ("eval.ed_particles", cfg.eval.ed_particles,
                                                                  evaluation)]
        # the exact reference: as many points as the product of its sizes (a grid, or weighted proposals)
        exact_points = math.prod(cfg.model.exact.values()) if cfg.model.exact else 0
        return [("data.n_train", cfg.data.n_train, 4 * cfg.data.n_train * pair),
                ("filter.particles", f.particles, 4 * f.particles * pair * (2 * cfg.eval.repeats + 2)),
                ("model.exact", "{" + ", ".join(f"{k}: {v}" for k, v in cfg.model.exact.items()) + "}",
                 6 * exact_points * pair)]

    def networks(self, seed: int, runs: int = 1, standardise_state: bool = False):
        """Fresh seeded conditional networks (phi, U) on the device, ``runs`` of them stacked."""
        return build_networks(self.manifold, self.settings.network, seed, self.device, cond_dim=self.model.obs_dim,
                              runs=runs, standardise_state=standardise_state)

    def meta(self) -> dict:
        """What a checkpoint of this run must match to be resumed."""
        return {"manifold": self.manifold.name, "network": asdict(self.settings.network),
                "embed_dim": self.manifold.embed_dim, "tangent_dim": self.manifold.tangent_dim,
                "cond_dim": self.model.obs_dim, "mode": self.settings.model.mode, "model": self.settings.model.name}

    def to_device(self, data: TrainData) -> TrainData:
        dev = self.device
        return replace(data, p=data.p.to(dev), q=data.q.to(dev), p_cond=data.p_cond.to(dev),
                       q_cond=data.q_cond.to(dev))
