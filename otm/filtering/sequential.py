"""Sequential filtering of K runs side by side: propagate at every tick, update when a measurement arrives.

Every filter implements :class:`SequentialFilter` (``start``, ``predict``, ``update``, ``point``,
``expectation``) for any :class:`~otm.filtering.model.StateSpaceModel`; :func:`run_filters` drives
them over one :class:`~otm.filtering.model.Simulation` and scores them with the model's own
``errors`` at every tick. Measurements may arrive at a lower rate than the inputs: the filters
propagate at every tick and update only at ``sim.obs_ticks``.
"""

from __future__ import annotations

import copy
import logging
import math
import time
from dataclasses import dataclass, field
from typing import Callable

import torch
from tqdm.auto import tqdm

from otm import stopping
from otm.filtering.state_space import Simulation, StateSpaceModel

log = logging.getLogger(__name__)


class SequentialFilter:
    """A filter of K runs at once. Subclasses set ``name`` and implement the five methods."""

    name: str = "filter"

    def supports(self, model: StateSpaceModel) -> str | None:
        """None if the filter runs on ``model``, else why not (one line)."""
        return None

    def start(self, model: StateSpaceModel, sim: Simulation, generator: torch.Generator,
              prior_generator: torch.Generator | None = None) -> None:
        """The prior of every run of ``sim`` (particles drawn with ``prior_generator`` when given)."""
        raise NotImplementedError

    def predict(self, u: torch.Tensor | None) -> None:
        """One tick of the process model with the inputs ``u`` (K, input_dim) or None."""
        raise NotImplementedError

    def update(self, y: torch.Tensor) -> None:
        """The analysis step with one measurement per run, y (K, m)."""
        raise NotImplementedError

    def point(self) -> torch.Tensor:
        """The point estimate of every run, (K, *point)."""
        raise NotImplementedError

    def expectation(self, fn: Callable[[torch.Tensor], torch.Tensor]) -> torch.Tensor:
        """E[fn(x)] under the filter's posterior for every run, (K,); fn maps (K, n, *point) to (K, n)."""
        raise NotImplementedError

    def snapshot(self) -> torch.Tensor:
        """What a figure shows of the filter now: particles (K, n, *point), or the point estimate (K, 1, *point)."""
        return self.point().unsqueeze(1)

    @property
    def diagnostics(self) -> dict:
        """Numbers a filter gathers while it runs (SIR's effective sample sizes, training times)."""
        return {}

    #: what a filter costs, per run: model propagations (one particle one tick), readings simulated, and
    #: likelihood evaluations (:meth:`count` adds to them)
    COSTS = ("propagations", "readings", "likelihoods")

    def count(self, kind: str, n: float) -> None:
        """Add ``n`` per run to the cost ``kind`` (one of :data:`COSTS`)."""
        self.costs[kind] = self.costs.get(kind, 0) + n

    @property
    def costs(self) -> dict:
        if "_costs" not in self.__dict__:
            self._costs = dict.fromkeys(self.COSTS, 0)
        return self._costs

    def reset_costs(self) -> None:
        self._costs = dict.fromkeys(self.COSTS, 0)

    def posterior_draws(self, n: int, generator: torch.Generator) -> torch.Tensor:
        """n draws of every run's posterior, (K, n, *point), for comparing with a reference: here the point
        estimate repeated (a filter that carries a distribution overrides it)."""
        p = self.point()
        return p.unsqueeze(1).expand(p.shape[0], n, *p.shape[1:])

    #: the attributes that make up the filter's state between two ticks (tensors, numbers, lists)
    state_keys: tuple[str, ...] = ()

    def memory_needs(self, model: StateSpaceModel, runs: int) -> list[tuple[str, object, float]]:
        """(key, its value, bytes) of what the filter holds at once for ``runs`` runs side by side."""
        return []

    def state_dict(self) -> dict:
        """The filter's state between two ticks, copied: what :meth:`load_state_dict` continues from
        (after :meth:`start` on the same model and runs). Generators are saved by their state."""
        out = {"_costs": dict(self.costs)}
        for key in self.state_keys:
            v = getattr(self, key)
            if isinstance(v, torch.Generator):
                v = {"generator": v.get_state()}
            out[key] = copy.deepcopy(v)
        return out

    def load_state_dict(self, state: dict) -> None:
        self._costs = dict(state.get("_costs", dict.fromkeys(self.COSTS, 0)))
        for key in self.state_keys:
            v = state[key]
            if isinstance(getattr(self, key, None), torch.Generator) and isinstance(v, dict):
                getattr(self, key).set_state(v["generator"])
            else:
                setattr(self, key, copy.deepcopy(v))


class ParticleFilter(SequentialFilter):
    """A filter that carries n particles per run; subclasses implement ``update``."""

    state_keys = ("x", "generator")

    def __init__(self, particles: int):
        self.n = int(particles)
        self.x: torch.Tensor | None = None

    def memory_needs(self, model, runs):
        # the particles, their propagation and the update's copy, each point as float32 (float64 inside
        # the metrics: twice that)
        point = 8 * max(1, math.prod(model.manifold.point_shape))
        return [("filter.particles", self.n, 3 * runs * self.n * (point + 8 * model.obs_dim))]

    def start(self, model, sim, generator, prior_generator=None):
        self.model, self.generator = model, generator
        self.reset_costs()
        self.x = model.filter_prior(sim, self.n, generator if prior_generator is None else prior_generator)

    def predict(self, u):
        self.x = self.model.propagate(self.x, u, self.generator)
        self.count("propagations", self.x.shape[1])

    def posterior_draws(self, n, generator):
        """The particles, or a random n of them (for each run its own subset)."""
        x = self.x
        if x.shape[1] <= n:
            return x
        keep = torch.argsort(torch.rand(x.shape[:2], generator=generator), dim=1)[:, :n]
        return x[torch.arange(x.shape[0])[:, None], keep]

    def point(self):
        return self.model.manifold.mean(self.x)

    def expectation(self, fn):
        return fn(self.x).double().mean(-1)

    def snapshot(self):
        return self.x


#: the most particles of run 0 a snapshot keeps (figures show densities; a million particles a tick
#: would hold gigabytes the filters need)
SNAPSHOT_POINTS = 20_000


def _figure_points(points: torch.Tensor, tick: int) -> torch.Tensor:
    """At most :data:`SNAPSHOT_POINTS` of a snapshot's points, a random subset fixed by the tick."""
    if points.shape[0] <= SNAPSHOT_POINTS:
        return points
    keep = torch.randperm(points.shape[0], generator=torch.Generator().manual_seed(tick))[:SNAPSHOT_POINTS]
    return points[keep.to(points.device)]


@dataclass
class FilterRun:
    """What :func:`run_filters` returns: per-tick squared errors and estimates, figures' snapshots, timings."""

    #: filter -> error name -> (K, T) squared errors at ticks 1..T
    sq_errors: dict[str, dict[str, torch.Tensor]]
    #: filter -> (K, T + 1, *point) point estimates at ticks 0..T
    estimates: dict[str, torch.Tensor]
    #: filter -> (S, n, *point) run 0's particles at the snapshot ticks
    snapshots: dict[str, torch.Tensor]
    snapshot_ticks: list[int]
    #: filter -> seconds spent in its predict and update calls
    seconds: dict[str, float]
    diagnostics: dict[str, dict] = field(default_factory=dict)
    #: filter -> tick -> (K,) energy distance of its particles to the reference filter's draws
    reference_ed: dict[str, dict[int, torch.Tensor]] = field(default_factory=dict)
    #: filter -> tick -> (K,) the same between two independent reference draws of as many points
    reference_floor: dict[str, dict[int, torch.Tensor]] = field(default_factory=dict)
    #: filter -> name -> (K, M) the model's calibration at every measurement tick
    calibration: dict[str, dict[str, torch.Tensor]] = field(default_factory=dict)
    #: with ``record_reference``: (K, T + 1, n, *point) the reference's draws at ticks 0..T
    reference_draws: torch.Tensor | None = None


def _reference_distances(model, filters: dict, reference: str, generator: torch.Generator, cap: int):
    """Each particle filter's energy distance to draws of the ``reference`` filter, run by run, and the
    noise floor of as many points: ({filter: (K,)}, {filter: (K,)}), on the embedded points. A filter
    is scored on its :meth:`~SequentialFilter.posterior_draws`, at most ``cap`` of them, so the cost
    (O(n^2) a run) does not grow with the ensemble."""
    from otm.metrics import energy_distances

    ref = filters[reference]
    m = model.manifold

    def embed(x):
        return m.embed(x.double()).reshape(x.shape[0], x.shape[1], -1)

    ed, floor, draws = {}, {}, {}
    for name, f in filters.items():
        if name == reference or getattr(f, "x", None) is None:
            continue
        x = f.posterior_draws(cap, generator)
        n = x.shape[1]
        if n not in draws:
            a = embed(ref.posterior_draws(n, generator))
            r = a.shape[1]      # fewer than n where the reference carries fewer points
            # the floor is the expected distance of independent n- and r-point draws, E|X - X'| (1/n + 1/r),
            # with E|X - X'| the mean over the draw's r (r - 1) distinct pairs (one realised distance
            # scatters by tens of percent)
            pairs = torch.stack([torch.cdist(a[i], a[i]).sum() for i in range(a.shape[0])])  # run by run: r^2 each
            draws[n] = (a, (pairs / (r * (r - 1)) * (1.0 / n + 1.0 / r)).cpu())
            stopping.check()
        a, floor[name] = draws[n]
        ed[name] = energy_distances(embed(x), a).cpu()
    return ed, floor


class LoopInterrupted(stopping.Interrupted):
    """A stop during :class:`FilterLoop`, with the loop's state after its last whole tick (``state``)."""

    def __init__(self, signum: int, tick: int, state: dict):
        super().__init__(signum, "tick", tick)
        self.state = state


class FilterLoop:
    """Every filter over the ticks of one :class:`~otm.filtering.state_space.Simulation`, resumable at any tick.

    :func:`run_filters` documents the arguments. :meth:`state_dict` is the loop after its last whole
    tick (every filter's state, the records so far, the reference draws' generator): a loop started
    the same way and loaded with it continues as if it had never stopped.
    """

    def __init__(self, model: StateSpaceModel, sim: Simulation, filters: dict[str, SequentialFilter],
                 generators: dict[str, torch.Generator] | None = None, prior_seed: int = 0,
                 snapshot_ticks: list[int] | None = None, desc: str = "filter",
                 reference: str | None = None, reference_ticks: list[int] = (), reference_particles: int = 4000,
                 record_reference: bool = False):
        for name, f in filters.items():
            why = f.supports(model)
            if why:
                raise ValueError(f"filter {name}: {why}")
        if generators is None:
            generators = {k: torch.Generator().manual_seed(i + 1) for i, k in enumerate(filters)}
        self.model, self.sim, self.filters, self.desc = model, sim, filters, desc
        self.obs_at = {int(t): j for j, t in enumerate(sim.obs_ticks.tolist())}
        self.snap = sorted(set([0, *self.obs_at]) if snapshot_ticks is None else snapshot_ticks)
        self.reference, self.reference_particles = reference, int(reference_particles)
        self.ref_ticks = set(reference_ticks) if reference is not None else set()
        self.ref_gen = torch.Generator().manual_seed(int(prior_seed) + 1)
        self.calib_gen = torch.Generator().manual_seed(int(prior_seed) + 2)
        self.seconds = dict.fromkeys(filters, 0.0)
        for name, f in filters.items():
            t0 = time.perf_counter()
            f.start(model, sim, generators[name], torch.Generator().manual_seed(int(prior_seed)))
            self.seconds[name] += time.perf_counter() - t0
        self.tick = 0
        self.estimates = {k: [f.point().detach().cpu()] for k, f in filters.items()}
        self.snapshots = {k: [_figure_points(f.snapshot()[0].detach(), 0).cpu()] if 0 in self.snap else []
                          for k, f in filters.items()}
        self.sq: dict[str, dict[str, list]] = {k: {} for k in filters}
        self.calib: dict[str, dict[str, list]] = {k: {} for k in filters}
        self.ref_ed: dict = {}
        self.ref_floor: dict = {}
        # the reference's draws at every tick, for a later run to replay (its own generator: the scores'
        # draws stay those of a run that records nothing)
        self.record_gen = torch.Generator().manual_seed(int(prior_seed) + 3)
        self.recorded = [self._reference_draws()] if record_reference and reference is not None else None

    def _reference_draws(self) -> torch.Tensor:
        """What a replay of the reference needs at this tick: its draws, at most ``reference_particles``."""
        return self.filters[self.reference].posterior_draws(self.reference_particles,
                                                          self.record_gen).detach().cpu().clone()

    def state_dict(self) -> dict:
        """The loop after its last whole tick, copied."""
        return {"tick": self.tick, "filters": {k: f.state_dict() for k, f in self.filters.items()},
                "estimates": {k: list(v) for k, v in self.estimates.items()},
                "snapshots": {k: list(v) for k, v in self.snapshots.items()},
                "sq": {k: {e: list(v) for e, v in errs.items()} for k, errs in self.sq.items()},
                "calib": {k: {e: list(v) for e, v in c.items()} for k, c in self.calib.items()},
                "calib_gen": self.calib_gen.get_state(),
                "ref_ed": copy.deepcopy(self.ref_ed), "ref_floor": copy.deepcopy(self.ref_floor),
                "ref_gen": self.ref_gen.get_state(), "seconds": dict(self.seconds),
                "recorded": None if self.recorded is None else list(self.recorded),
                "record_gen": self.record_gen.get_state()}

    def load_state_dict(self, state: dict) -> None:
        self.tick = int(state["tick"])
        for k, f in self.filters.items():
            f.load_state_dict(state["filters"][k])
        self.estimates = {k: list(v) for k, v in state["estimates"].items()}
        self.snapshots = {k: list(v) for k, v in state["snapshots"].items()}
        self.sq = {k: {e: list(v) for e, v in errs.items()} for k, errs in state["sq"].items()}
        self.calib = {k: {e: list(v) for e, v in c.items()} for k, c in state["calib"].items()}
        self.calib_gen.set_state(state["calib_gen"])
        self.ref_ed, self.ref_floor = copy.deepcopy(state["ref_ed"]), copy.deepcopy(state["ref_floor"])
        self.ref_gen.set_state(state["ref_gen"])
        self.seconds = dict(state["seconds"])
        if self.recorded is not None:
            self.recorded = list(state["recorded"])
            self.record_gen.set_state(state["record_gen"])

    def run(self) -> "FilterRun":
        """The ticks after :attr:`tick`, to the end; a stop raises :class:`LoopInterrupted` with the
        state after the last whole tick."""
        sim, filters = self.sim, self.filters
        bar = tqdm(range(self.tick + 1, sim.steps + 1), desc=self.desc, unit="tick", dynamic_ncols=True,
                   leave=False, mininterval=0.5, initial=self.tick, total=sim.steps)
        for t in bar:
            u = None if sim.inputs is None else sim.inputs[:, t - 1]
            j = self.obs_at.get(t)
            # an update can be stopped midway (the OT filter's training): keep the tick's starting point
            before = self.state_dict() if j is not None else None
            try:
                self._tick(t, u, j)
            except stopping.Interrupted as e:
                raise LoopInterrupted(e.signum, t - 1, before) from None
            self.tick = t
            signum = stopping.requested()
            if signum is not None:
                raise LoopInterrupted(signum, t, self.state_dict())
        bar.close()
        return FilterRun(sq_errors={k: {e: torch.stack(v, 1) for e, v in errs.items()} for k, errs in self.sq.items()},
                         estimates={k: torch.stack(v, 1) for k, v in self.estimates.items()},
                         snapshots={k: torch.stack(v) if v else torch.empty(0) for k, v in self.snapshots.items()},
                         snapshot_ticks=self.snap, seconds=self.seconds,
                         diagnostics={k: {**f.diagnostics, "costs": dict(f.costs)} for k, f in filters.items()},
                         calibration={k: {c: torch.stack(v, 1) for c, v in cs.items()} for k, cs in self.calib.items()},
                         reference_ed=self.ref_ed, reference_floor=self.ref_floor,
                         reference_draws=None if self.recorded is None else torch.stack(self.recorded, 1))

    def _tick(self, t: int, u, j: int | None) -> None:
        sim, model = self.sim, self.model
        for name, f in self.filters.items():
            t0 = time.perf_counter()
            f.predict(u)
            if j is not None:
                f.update(sim.observations[:, j])
            self.seconds[name] += time.perf_counter() - t0
            for err, v in model.errors(sim.truth[:, t], f).items():
                self.sq[name].setdefault(err, []).append(v.detach().double().cpu())
            if j is not None:
                for c, v in model.calibration(sim.truth[:, t], f, self.calib_gen).items():
                    self.calib[name].setdefault(c, []).append(v.detach().double().cpu())
            self.estimates[name].append(f.point().detach().cpu())
            if t in self.snap:
                self.snapshots[name].append(_figure_points(f.snapshot()[0].detach(), t).cpu())
        if t in self.ref_ticks:
            ed, floor = _reference_distances(model, self.filters, self.reference, self.ref_gen,
                                             self.reference_particles)
            for name in ed:
                self.ref_ed.setdefault(name, {})[t] = ed[name]
                self.ref_floor.setdefault(name, {})[t] = floor[name]
        if self.recorded is not None:
            self.recorded.append(self._reference_draws())


def run_filters(model: StateSpaceModel, sim: Simulation, filters: dict[str, SequentialFilter],
                generators: dict[str, torch.Generator] | None = None, prior_seed: int = 0,
                snapshot_ticks: list[int] | None = None, desc: str = "filter",
                reference: str | None = None, reference_ticks: list[int] = (),
                reference_particles: int = 4000) -> FilterRun:
    """Run every filter over the ticks of ``sim`` on the same truths, inputs and measurements.

    ``generators`` holds one seeded generator per filter (default: seeded 1, 2, ...); every filter
    draws its prior particles from a generator seeded ``prior_seed``, so filters with as many
    particles start from the same ones; ``snapshot_ticks`` (default: every
    measurement tick and tick 0) selects what figures keep of run 0. A stop requested by a signal
    (:mod:`otm.stopping`) raises :class:`LoopInterrupted` (the state after the last whole tick, from
    which :class:`FilterLoop` continues). ``reference`` names a filter with ``draws(n, generator)``
    (the exact filter): at ``reference_ticks`` every particle filter's energy distance to its draws is
    measured, with the noise floor, on at most ``reference_particles`` of its particles.
    """
    return FilterLoop(model, sim, filters, generators, prior_seed, snapshot_ticks, desc, reference,
                      reference_ticks, reference_particles).run()
