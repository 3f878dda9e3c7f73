"""State-space models: the one interface every filter and runner uses.

A model is a manifold, a prior, a process model ``propagate(x, u, generator)`` driven by
inputs (odometry, a gyro, a known velocity; optional), and an observation model
``observe`` / ``log_likelihood``. Models with additive Gaussian observation noise also
give ``h`` and ``noise_std``. A *likelihood-free* model gives only the reading simulator ``observe``
(``noise_std = None`` and no ``log_likelihood``): the filters that weigh by p(y | x) refuse it
(:func:`likelihood_refusal`), and the OT filter, the EnKF (on simulated readings), ``abc`` and
``abc_smc`` run. A model may add an exact reference
posterior (static examples), the states consistent with an observation (for mode masses),
its own error metrics, and a figure.

Shapes: points are in the manifold's native representation with any leading batch dims;
a particle ensemble of K runs is ``(K, n, *point)``. An observation of such an ensemble is
``(K, m)`` (one per run), inputs ``(K, input_dim)``.

A model kind's keys are its ``Settings`` (a :class:`~otm.settings.ModelSettings` subclass, next to
the class). Models are registered by their kind (``@register_model("circle_range")``) and built
from the ``model`` config group by :func:`build_model`; ``model.kind`` may also name a class outside
otm as ``module:Class``. A model defined in Python needs no registration to run through
:func:`otm.filtering.sequential.run_filters`.
"""

from __future__ import annotations

import copy
import importlib
import math
import sys
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import torch

from otm.checks import ConfigError
from otm.manifolds import Manifold
from otm.registry import Registry
from otm.settings import ModelSettings

#: kind -> model class (filled by @register_model)
MODELS: Registry[type["StateSpaceModel"]] = Registry("model kind", "model.kind")


def register_model(kind: str):
    """Class decorator: make a model buildable from a config with ``model.kind: <kind>``."""
    def deco(cls):
        cls.kind = kind
        if cls.Settings.__dataclass_fields__["kind"].default != kind:
            raise TypeError(f"{cls.__name__}.Settings.kind must default to {kind!r}")
        return MODELS.register(kind)(cls)
    return deco


@dataclass
class Simulation:
    """K simulated runs of a dynamic model, what the filters see and the truth they are scored on.

    truth (K, T + 1, *point): the states at ticks 0..T; inputs (K, T, input_dim) or None: what the
    filters receive to propagate from tick t - 1 to t (column t - 1); obs_ticks (M,): the ticks
    1..T at which a measurement arrives; observations (K, M, m); prior_mean / prior_cov: a
    Gaussian prior per run in the model's error coordinates (Kalman-type filters), when the
    model has one.
    """

    truth: torch.Tensor
    inputs: torch.Tensor | None
    obs_ticks: torch.Tensor
    observations: torch.Tensor
    prior_mean: torch.Tensor | None = None
    prior_cov: torch.Tensor | None = None

    @property
    def runs(self) -> int:
        return self.truth.shape[0]

    @property
    def steps(self) -> int:
        return self.truth.shape[1] - 1

    def with_constant_input(self, u: float) -> "Simulation":
        """The same runs with the filters told the input is ``u`` at every tick (an assumed velocity)."""
        if self.inputs is None:
            raise ValueError("this model takes no inputs: an assumed input has nothing to replace")
        return replace(self, inputs=torch.full_like(self.inputs, float(u)))

    def select(self, runs: list[int]) -> "Simulation":
        """The runs ``runs`` only."""
        idx = torch.as_tensor(runs, dtype=torch.long)
        pick = (lambda t: None if t is None else t[idx])
        return replace(self, truth=self.truth[idx], inputs=pick(self.inputs), observations=self.observations[idx],
                       prior_mean=pick(self.prior_mean), prior_cov=pick(self.prior_cov))


def has_likelihood(model) -> bool:
    """Whether ``model`` gives log p(y | x): its own ``log_likelihood``, or additive Gaussian noise (``noise_std``)."""
    return type(model).log_likelihood is not StateSpaceModel.log_likelihood or model.noise_std is not None


def likelihood_refusal(model, what: str) -> str | None:
    """Why ``what`` (a filter weighing by p(y | x)) cannot run on a likelihood-free ``model``, else None."""
    if has_likelihood(model):
        return None
    return (f"{what} weighs particles by p(y | x), and {type(model).__name__} is likelihood-free (it simulates "
            f"readings, observe, but gives no log_likelihood); run the filters that need only the simulator: "
            f"ot, enkf, abc, abc_smc")


class StateSpaceModel:
    """A prior, a process model and an observation model on ``manifold``."""

    #: registry key (set by :func:`register_model`)
    kind: str = ""
    #: the model kind's keys (``model.*``): a :class:`~otm.settings.ModelSettings` subclass
    Settings: type[ModelSettings] = ModelSettings
    manifold: Manifold
    #: length of one observation
    obs_dim: int = 1
    #: length of one input (0: no inputs)
    input_dim: int = 0
    #: std of the additive Gaussian observation noise (None: the likelihood is not of that form)
    noise_std: float | None = None
    @classmethod
    def from_settings(cls, settings) -> "StateSpaceModel":
        """The model of its ``model`` config group (an instance of :attr:`Settings`)."""
        raise NotImplementedError(f"{cls.__name__} is not buildable from a config")

    # ---- prior and observations -------------------------------------------------------

    def sample_prior(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """n draws of the prior, ``(n, *point)``."""
        raise NotImplementedError

    def h(self, x: torch.Tensor) -> torch.Tensor:
        """Noise-free observation of points ``(..., *point)``: ``(..., obs_dim)``."""
        raise NotImplementedError(f"{type(self).__name__} has no observation function h")

    def observe(self, x: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """Noisy observations h(x) + W, W ~ N(0, noise_std^2 I): ``(..., obs_dim)``."""
        hx = self.h(x)
        noise = torch.randn(hx.shape, generator=generator, dtype=hx.dtype, device=hx.device)
        return hx + self.noise_std * noise

    def log_likelihood(self, y: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """log p(y | x) for particles x ``(*lead, n, *point)`` and y ``(m,)`` or ``(*lead, m)``: ``(*lead, n)``.

        The normalised Gaussian of the additive-noise models; others override it.
        """
        if self.noise_std is None:
            raise NotImplementedError(f"{type(self).__name__} is likelihood-free: it gives readings (observe) "
                                      f"but no log_likelihood")
        hx = self.h(x)
        y = torch.as_tensor(y, dtype=hx.dtype, device=hx.device)
        y = y.reshape(*y.shape[:-1], 1, self.obs_dim) if y.dim() >= 1 else y.reshape(1, 1)
        r = (y - hx) / self.noise_std
        const = self.obs_dim * (math.log(self.noise_std) + 0.5 * math.log(2.0 * math.pi))
        return -0.5 * (r * r).sum(-1) - const

    def tempered(self, stages: int) -> "StateSpaceModel":
        """The model whose likelihood is this one's to the power 1 / stages: the noise std times sqrt(stages).

        For additive Gaussian noise N(y; h(x), s^2)^(1/K) is, up to a constant, N(y; h(x), K s^2), so
        ``stages`` updates with the tempered model at the same y give this model's posterior.
        """
        if self.noise_std is None:
            raise ValueError(f"{type(self).__name__}: the likelihood is not additive Gaussian noise "
                             f"(noise_std is None), so it has no tempered model")
        out = copy.copy(self)
        out.noise_std = self.noise_std * math.sqrt(stages)
        return out

    # ---- dynamics ---------------------------------------------------------------------

    def propagate(self, x: torch.Tensor, u: torch.Tensor | None,
                  generator: torch.Generator | None = None) -> torch.Tensor:
        """One tick of the process model with its noise for particles x ``(K, n, *point)``, u ``(K, input_dim)``."""
        raise NotImplementedError(f"{type(self).__name__} defines no propagate (the process model)")

    def simulate(self, runs: int, steps: int, generator: torch.Generator | None = None) -> Simulation:
        """``runs`` independent truths over ``steps`` ticks, with the filters' inputs and the measurements."""
        raise NotImplementedError(f"{type(self).__name__} defines no simulate (truths and measurements)")

    @classmethod
    def is_dynamic(cls) -> bool:
        """Whether the class defines its own dynamics (``propagate`` and ``simulate``)."""
        return cls.propagate is not StateSpaceModel.propagate and cls.simulate is not StateSpaceModel.simulate

    def filter_prior(self, sim: Simulation, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """The filters' n initial particles for every run, ``(K, n, *point)`` (default: the model's prior)."""
        return torch.stack([self.sample_prior(n, generator) for _ in range(sim.runs)])

    # ---- scoring ----------------------------------------------------------------------

    def errors(self, truth: torch.Tensor, estimate) -> dict[str, torch.Tensor]:
        """Squared errors of a filter's estimate against the truth ``(K, *point)``: name -> ``(K,)``.

        ``estimate`` is a filter (:class:`otm.filtering.sequential.SequentialFilter`): its point
        estimate ``estimate.point()`` and expectations ``estimate.expectation(fn)``. Default: the
        squared geodesic distance of the point estimate.
        """
        return {"sq_dist": self.manifold.sq_dist(estimate.point().double(), truth.double())}

    #: how each error is reported: name -> (label, unit, scale applied to the root mean square)
    error_labels: dict[str, tuple[str, str, float]] = {"sq_dist": ("geodesic distance", "", 1.0)}

    def calibration(self, truth: torch.Tensor, estimate, generator: torch.Generator) -> dict[str, torch.Tensor]:
        """Whether a filter's posterior is as wide as its errors: name -> (K,) values, averaged over ticks
        and runs (coverage of credible sets, or a normalised error). Default: none."""
        return {}

    # ---- static examples: reference posterior, consistent states ----------------------

    def reference_posterior(self, y: torch.Tensor, sizes: dict, generator: torch.Generator | None = None):
        """(points, weights, sampler(k, generator), extra numbers) of the exact posterior given y, or None."""
        return None

    def consistent_states(self, y: torch.Tensor) -> torch.Tensor | None:
        """The states that explain y exactly (the posterior's modes), ``(k, *point)``, or None."""
        return None

    def summary(self, points: torch.Tensor) -> dict:
        """Model-specific numbers of a posterior sample (e.g. mean and covariance), for metrics.json."""
        return {}

    def __repr__(self) -> str:
        return f"{type(self).__name__}(obs_dim={self.obs_dim}, noise_std={self.noise_std})"


def weighted_sampler(points: torch.Tensor, weights: torch.Tensor,
                     jitter: Callable | None = None) -> Callable[[int, torch.Generator | None], torch.Tensor]:
    """sample(k, generator) -> k draws of sum_i w_i delta_{p_i}, optionally spread over each grid cell."""
    w = weights.double()

    def sample(k: int, g: torch.Generator | None = None) -> torch.Tensor:
        idx = torch.multinomial(w, k, replacement=True, generator=g)
        z = points[idx]
        return jitter(z, g) if jitter is not None else z

    return sample


#: the hint for a model file that nests its keys under ``model:``
MODEL_LEVEL_HINT = ("a model file holds the model's keys at its top level (kind, name, noise_std, ...): drop its "
                    "`model:` level and any `# @package _global_`; a filter recipe goes in recipe/<name>.yaml")


def model_class(kind: str) -> type[StateSpaceModel]:
    """The class of ``model.kind``: a registered kind, or ``module:Class`` imported from the Python path
    (the working directory included) for a model that lives outside otm."""
    if not isinstance(kind, str) or ":" not in kind:
        return MODELS[kind]
    module, _, name = kind.partition(":")
    if "" not in sys.path and str(Path.cwd()) not in sys.path:
        sys.path.append(str(Path.cwd()))
    try:
        cls = getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as e:
        raise ConfigError(f"model.kind={kind!r}: cannot import {name} from {module} ({e}); registered kinds: "
                          f"{', '.join(MODELS.names())}") from None
    if not (isinstance(cls, type) and issubclass(cls, StateSpaceModel)):
        raise ConfigError(f"model.kind={kind!r}: {module}.{name} is not a StateSpaceModel subclass")
    return cls


def model_settings(node) -> ModelSettings:
    """The typed, checked settings of a ``model`` config node (its kind's ``Settings``), from a mapping
    or from settings already typed."""
    from otm.settings import from_config_node

    if not isinstance(node, ModelSettings) and "model" in dict(node):
        raise ConfigError(f"model.model: {MODEL_LEVEL_HINT}")
    kind = node.kind if isinstance(node, ModelSettings) else dict(node).get("kind", ModelSettings.kind)
    cls = model_class(kind).Settings
    settings = node if isinstance(node, cls) else from_config_node(node, cls, "model")
    settings.check("model")
    return settings


def build_model(settings: ModelSettings) -> StateSpaceModel:
    """The model of a ``model`` config group (typed by :func:`model_settings`)."""
    return model_class(settings.kind).from_settings(settings)
