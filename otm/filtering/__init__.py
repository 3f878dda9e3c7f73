"""Filtering on manifolds: state-space models, the sequential OT filter and its baselines.

- :mod:`otm.filtering.model`: the :class:`StateSpaceModel` interface, :class:`Simulation`, the registry
- :mod:`otm.filtering.models`, :mod:`otm.filtering.localization`: the registered models
- :mod:`otm.filtering.sequential`: :func:`run_filters`, the loop every filter runs in
- :mod:`otm.filtering.ot_filter`, :mod:`otm.filtering.sir`, :mod:`otm.filtering.enkf`, :mod:`otm.filtering.iekf`
- :mod:`otm.filtering.grid`: the exact filter of models whose state is independent angles
- :mod:`otm.filtering.conditional`: the conditional map of eq. max-min-OT-FPF
"""

from otm.filtering import localization, models
from otm.filtering.filters import FILTERS, make_filters
from otm.filtering.grid import ProductGridFilter
from otm.filtering.model import MODELS, Simulation, StateSpaceModel, build_model, register_model
from otm.filtering.sequential import FilterRun, ParticleFilter, SequentialFilter, run_filters

#: the modules whose classes register themselves (@register_model) on import
MODEL_MODULES = (models, localization)

__all__ = ["FILTERS", "make_filters", "MODELS", "Simulation", "StateSpaceModel", "build_model", "register_model", "FilterRun",
           "ParticleFilter", "ProductGridFilter", "SequentialFilter", "run_filters"]
