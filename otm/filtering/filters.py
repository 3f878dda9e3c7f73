"""The filters `otm filter` can run, by name: :data:`FILTERS`, a registry of factories.

Every factory takes the same keyword arguments, all explicit and each a plain value or typed
settings group: ``particles`` (int), ``filter`` (:class:`~otm.settings.FilterSettings`), ``network``
(:class:`~otm.settings.NetworkSettings`), ``optimizer`` (:class:`~otm.settings.OptimizerSettings`),
``exact`` (the model's ``model.exact`` sizes), ``seed``, ``device`` and ``compile``; it uses those it
needs. The first of :data:`REFERENCES` among a run's filters is the reference the others are scored
against. A new filter is one :class:`~otm.filtering.sequential.SequentialFilter` class plus one
registered factory here.
"""

from __future__ import annotations

from dataclasses import replace

from otm.checks import ConfigError
from otm.filtering.abc_smc import ABCSMCFilter
from otm.filtering.enkf import EnKFFilter, GatedEnKFFilter
from otm.filtering.gibbs_reference import PathGibbsFilter
from otm.filtering.grid import ProductGridFilter
from otm.filtering.iekf import InvariantEKF
from otm.filtering.ot_filter import ABCFilter, GaussianMapFilter, OTFilter
from otm.filtering.sequential import SequentialFilter
from otm.filtering.sir import ProductSIRFilter, SIRFilter
from otm.filtering.smc_reference import TemperedSMCFilter
from otm.registry import Registry
from otm.settings import FilterConfig, FilterSettings, NetworkSettings, OptimizerSettings

#: the most points the exact filter draws for a figure's snapshot
SNAPSHOT_DRAWS = 4000

#: the reference filters, in the order one is picked as the reference of a run that has several
REFERENCES = ("exact", "gibbs_reference_long", "gibbs_reference", "smc_reference")


def reference_of(names) -> str | None:
    """The reference among the filters ``names`` (the first of :data:`REFERENCES` present), or None."""
    return next((k for k in REFERENCES if k in names), None)


#: name -> factory(**arguments above) -> SequentialFilter
FILTERS: Registry = Registry("filter", "filter.filters")


@FILTERS.register("ot")
def _ot(*, particles, filter, network, optimizer, seed, device, compile, **_):
    return OTFilter(particles, network, optimizer, filter, seed=seed, device=device, compile=compile)


@FILTERS.register("abc")
def _abc(*, particles, filter, network, optimizer, seed, device, **_):
    return ABCFilter(particles, network, optimizer, filter, seed=seed, device=device)


@FILTERS.register("gaussian")
def _gaussian(*, particles, filter, network, optimizer, seed, device, **_):
    return GaussianMapFilter(particles, network, optimizer, filter, seed=seed, device=device)


FILTERS.register("sir", lambda *, particles, filter, **_: SIRFilter(particles, filter.ess_threshold))
FILTERS.register("sir_reg", lambda *, particles, filter, **_: SIRFilter(particles, filter.ess_threshold,
                                                                        regularise=filter.sir_bandwidth))
FILTERS.register("sir_always", lambda *, particles, **_: SIRFilter(particles, always=True))
FILTERS.register("sir_product", lambda *, particles, filter, **_: ProductSIRFilter(particles, filter.ess_threshold))
# the reference where no exact filter exists: its own (large) number of particles
FILTERS.register("smc_reference", lambda *, filter, **_: TemperedSMCFilter(filter.reference_particles,
                                                                           filter.reference_moves))


def _path_gibbs(filter, scale: int) -> PathGibbsFilter:
    """The Gibbs path reference with ``scale`` times the chains and sweeps; with filter.reference_anneal
    rebuilt at the ticks it is scored at."""
    ticks = filter.ed_ticks if filter.reference_anneal else ()
    try:
        return PathGibbsFilter(scale * filter.reference_chains, scale * filter.reference_sweeps,
                               filter.reference_cells, anneal_ticks=ticks)
    except ValueError as e:
        raise ConfigError(f"filter.ed_ticks={list(ticks)!r} with filter.reference_anneal=true: {e}") from None


FILTERS.register("gibbs_reference", lambda *, filter, **_: _path_gibbs(filter, 1))
# the same sampler with twice the chains and twice the sweeps: run beside gibbs_reference, it is the reference
# that checks it (`filter.filters=[gibbs_reference_long,gibbs_reference]`)
FILTERS.register("gibbs_reference_long", lambda *, filter, **_: _path_gibbs(filter, 2))
FILTERS.register("enkf", lambda *, particles, **_: EnKFFilter(particles))


@FILTERS.register("enkf_gated")
def _enkf_gated(*, particles, filter, **_):
    if not filter.gate:
        raise ConfigError("filter.filters contains enkf_gated: it needs filter.gate > 0 (the robust gate's "
                          "half-width, in robust std); filter.gate=0 is the plain enkf")
    return GatedEnKFFilter(particles, filter.gate)


FILTERS.register("abc_smc", lambda *, particles, filter, **_: ABCSMCFilter(
    particles, filter.abc_smc_keep, filter.abc_smc_moves, filter.abc_smc_min_accept, filter.abc_smc_stages))
FILTERS.register("iekf", lambda **_: InvariantEKF())
# exact for models of independent angles (their grid hooks): cells per angle from model.exact.n_grid; its
# snapshots (what figures draw) as many points as the particle filters have, up to a few thousand
FILTERS.register("exact", lambda *, particles, exact, **_: ProductGridFilter(
    exact.get("n_grid", 2048), snapshot_draws=min(particles, SNAPSHOT_DRAWS)))


def build_filters(names, *, particles: int, filter: FilterSettings, network: NetworkSettings,
                  optimizer: OptimizerSettings, exact: dict | None = None, seed: int = 0, device="cpu",
                  compile: bool = False) -> dict[str, SequentialFilter]:
    """The filters ``names`` (``filter.filters``), each from its registered factory."""
    return {name: FILTERS[name](particles=int(particles), filter=filter, network=network, optimizer=optimizer,
                                exact=dict(exact or {}), seed=seed, device=device, compile=compile)
            for name in names}


def make_filters(names=("ot", "sir", "enkf"), particles: int = 1000, seed: int = 0, device="cpu",
                 compile: bool = False, optimizer: dict | None = None, network: dict | None = None,
                 filter: dict | None = None, exact: dict | None = None) -> dict[str, SequentialFilter]:
    """Filters by name for :func:`otm.filtering.run_filters`, from `otm filter`'s defaults.

    ``optimizer``, ``network`` and ``filter`` override keys of :class:`~otm.settings.OptimizerSettings`,
    :class:`~otm.settings.NetworkSettings` and :class:`~otm.settings.FilterSettings` (the OT filter's
    ``iterations_first``, ``lr_warm``, ``obs_per_particle``, ...), checked like a config's.
    """
    defaults = FilterConfig()
    groups = {"optimizer": (defaults.optimizer, optimizer), "network": (defaults.network, network),
              "filter": (defaults.filter, filter)}
    built = {}
    for group, (base, over) in groups.items():
        try:
            built[group] = replace(base, **over) if over else base
        except TypeError as e:
            raise ConfigError(f"{group}: {e}") from None
    for group in ("optimizer", "network"):
        built[group].check(group)
    return build_filters(names, particles=particles, seed=seed, device=device, compile=compile, exact=exact,
                         **built)
