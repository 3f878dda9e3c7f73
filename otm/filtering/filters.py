"""The filters `otm filter` can run, by name: each a factory from the run's settings.

A new filter is one :class:`~otm.filtering.sequential.SequentialFilter` class plus one entry here.
"""

from __future__ import annotations

from otm.filtering.enkf import EnKFFilter
from otm.filtering.grid import ProductGridFilter
from otm.filtering.iekf import InvariantEKF
from otm.filtering.ot_filter import OTFilter
from otm.filtering.sir import SIRFilter


def _ot(cfg, seed: int, device, compile: bool):
    return OTFilter(cfg.filter.particles, cfg.network, cfg.optimizer, cfg.filter, seed=seed, device=device,
                    compile=compile)


#: name -> factory(cfg: FilterConfig, seed, device, compile) -> SequentialFilter
FILTERS = {
    "ot": _ot,
    "sir": lambda cfg, **_: SIRFilter(cfg.filter.particles),
    "enkf": lambda cfg, **_: EnKFFilter(cfg.filter.particles),
    "iekf": lambda cfg, **_: InvariantEKF(),
    # exact for models of independent angles (their grid hooks): cells per angle from model.exact.n_grid
    "exact": lambda cfg, **_: ProductGridFilter(cfg.model.exact.get("n_grid", 2048), snapshot_draws=cfg.filter.particles),
}


def make_filters(names=("ot", "sir", "enkf"), particles: int = 1000, seed: int = 0, device="cpu",
                 compile: bool = False, optimizer: dict | None = None, network: dict | None = None,
                 schedule: dict | None = None) -> dict:
    """Filters by name for :func:`otm.filtering.run_filters`, from `otm filter`'s defaults.

    ``optimizer``, ``network`` and ``schedule`` override keys of :class:`~otm.settings.OptimizerSettings`,
    :class:`~otm.settings.NetworkSettings` and :class:`~otm.settings.SequentialSettings` (the OT filter's
    ``iterations_first``, ``lr_warm``, ``obs_per_particle``, ...), checked like a config's.
    """
    from dataclasses import replace

    from otm.settings import ConfigError, FilterConfig

    cfg = FilterConfig()
    parts = {"optimizer": optimizer, "network": network, "filter": schedule}
    for group, over in parts.items():
        if over:
            try:
                setattr(cfg, group, replace(getattr(cfg, group), **over))
            except TypeError as e:
                raise ConfigError(f"{group}: {e}") from None
    cfg.filter = replace(cfg.filter, particles=int(particles))
    for group in ("optimizer", "network"):
        getattr(cfg, group).check(group)
    unknown = [n for n in names if n not in FILTERS]
    if unknown:
        raise ConfigError(f"filters {unknown}: allowed: {', '.join(FILTERS)}")
    return {n: FILTERS[n](cfg, seed=seed, device=device, compile=compile) for n in names}
