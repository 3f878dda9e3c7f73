"""Typed settings: every key of `otm train` and `otm filter`, its default and what it allows.

The dataclass defaults below *are* otm's recipe: the YAML files under ``otm/conf/`` only hold what a
choice changes (a manifold, a paper case, a model's constants and recipe), the Python API starts from
the same dataclasses, and :func:`register` puts the two top-level schemas into Hydra's ConfigStore so
every composed config is typed (an unknown key or a wrong type fails while Hydra composes it). A
filtering model's own keys are a subclass of :class:`ModelSettings` next to its class
(``otm/filtering/models/``), stored under the ``model`` group by the command that runs it.

Naming: ``<Group>Settings`` is one group of keys (``filter.*`` is :class:`FilterSettings`),
``<Command>Config`` a command's whole config. Range checks live here, once: ``check(prefix)`` on
each group raises :class:`~otm.checks.ConfigError` with one line naming the key, the value and what
is allowed. This module imports only :mod:`otm.checks` (torch lazily, in :func:`resolve_device`), so
`otm --help` stays fast; names registered elsewhere (manifolds, model kinds, filters) are checked
where they are looked up.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, fields, is_dataclass
from typing import Any, Dict, List, Optional, Tuple

from otm.checks import ConfigError, check_bool, check_int, check_number, is_int, is_number, require

__all__ = ["ConfigError", "require", "setting", "ManifoldSettings", "DistributionSettings", "NetworkSettings",
           "OptimizerSettings", "DataSettings", "TransportEvalSettings", "MapSettings", "FilterEvalSettings",
           "ModelSettings", "FilterSettings", "RunSettings", "TrainConfig", "FilterConfig", "COMMANDS",
           "from_config", "from_config_node", "describe", "describe_subclass", "register", "resolve_device", "per_dims", "if_zero"]

#: network activations (otm.networks.mlp implements each)
ACTIVATIONS = ("relu", "tanh", "softplus", "silu", "celu", "gelu", "elu")
SCHEDULES = ("constant", "cosine", "exponential")
DEVICES = ("auto", "cpu", "cuda")
FILTER_MODES = ("static", "dynamic")


def setting(default: Any, help: str) -> Any:
    """A dataclass field with its meaning (``otm <command> --help`` and docs/configuration.md list it)."""
    if isinstance(default, (list, dict)):
        return field(default_factory=lambda d=default: type(d)(d), metadata={"help": help})
    return field(default=default, metadata={"help": help})


def _key(prefix: str, name: str) -> str:
    return f"{prefix}.{name}" if prefix else name


# ---- groups ------------------------------------------------------------------------------


@dataclass
class ManifoldSettings:
    """The manifold group (conf/manifold/<name>.yaml)."""

    name: str = setting("s1", "the manifold: s1, se2, so3, euclidean, torus (otm.manifolds.MANIFOLDS)")
    dim: Optional[int] = setting(None, "dimension of euclidean (R^dim) and torus (T^dim); null elsewhere")

    def check(self, prefix: str = "manifold") -> None:
        require(isinstance(self.name, str) and self.name != "", _key(prefix, "name"), self.name,
                "must name a manifold (otm.manifolds.MANIFOLDS checks which)")
        if self.dim is not None:
            check_int(_key(prefix, "dim"), self.dim, 1)

    def params(self) -> dict:
        """Keyword arguments of the manifold's class."""
        return {} if self.dim is None else {"dim": self.dim}


@dataclass
class DistributionSettings:
    """The distribution group: P (source) and Q (target), each ``{kind: ..., <parameters>}``.

    Kinds: uniform (low, high), gaussian (mean, scale), loop (base, direction, period),
    samples (path), mixture (components: name -> {kind, ..., weight}); otm.distributions checks them.
    """

    source: Dict[str, Any] = setting({}, "P: {kind, parameters} (the distribution group fills it; "
                                         "otm/conf/distribution/*.yaml)")
    target: Dict[str, Any] = setting({}, "Q: {kind, parameters}")


#: `network.input_gain: auto` on manifolds of dimension 1 (the steep S1 maps of docs/recipe.md)
AUTO_GAIN_ONE_DIM = 5.0


def filter_network() -> "NetworkSettings":
    """The filter's network defaults: input gain 5 on every manifold, as its recipes were measured."""
    return NetworkSettings(input_gain=AUTO_GAIN_ONE_DIM)


@dataclass
class NetworkSettings:
    """The network group: phi and U share this residual body (embedding -> width -> blocks)."""

    width: int = setting(32, "hidden width of phi and U")
    blocks: int = setting(2, "residual blocks")
    activation: str = setting("celu", f"one of {', '.join(ACTIVATIONS)}")
    zero_init: bool = setting(False, "true: phi and U start at 0 (the identity map)")
    input_gain: Any = setting("auto", "the embedding is multiplied by this before the first layer: a gain lets phi "
                                      "resolve steep maps (docs/recipe.md), and past one dimension makes it "
                                      "overfit (T^8: 6.6% L2-UVP at 5, 0.28% at 1, docs/map-benchmark.md); "
                                      "auto: 5 on manifolds of dimension 1 (S1), 1 elsewhere")
    entropic: Any = setting("auto", "transport maps (otm train, fit_transport): phi = the entropic c-transform of "
                                    "the exact dual between the training samples (+ the network, "
                                    "entropic_network), so T = exp(-grad phi) can jump where the optimal map "
                                    "splits (otm/transport/entropic.py, docs/map-benchmark.md); true | false | "
                                    "auto (on S1: dimension 1 and a fast exact solver, whose plan gives the dual of "
                                    "every sample). otm filter's conditional maps ignore it")
    entropic_atoms: int = setting(2048, "off the circle: target atoms of the entropic part, that many target "
                                        "training samples, each carrying the share of the samples nearest to it")
    entropic_sources: int = setting(10_000, "off the circle: source training samples its LP balances the atoms on "
                                            "(an exact LP of entropic_sources x entropic_atoms)")
    entropic_eps: float = setting(16.0, "its eps, in units of the median gap between a source sample's best and "
                                        "second-best atom score (the map blends ~sqrt of this many atoms)")
    entropic_network: bool = setting(False, "with the entropic part, also train phi's network (from 0) on what the "
                                            "part misses; false: phi is the part alone and only U trains")

    def check(self, prefix: str = "network") -> None:
        check_int(_key(prefix, "width"), self.width, 1)
        check_int(_key(prefix, "blocks"), self.blocks, 0)
        require(self.activation in ACTIVATIONS, _key(prefix, "activation"), self.activation,
                f"allowed: {', '.join(ACTIVATIONS)}")
        check_bool(_key(prefix, "zero_init"), self.zero_init)
        if self.input_gain != "auto":
            check_number(_key(prefix, "input_gain"), self.input_gain, positive=True,
                         allowed="must be > 0 or auto (5 on dimension 1, 1 elsewhere)")
        require(isinstance(self.entropic, bool) or self.entropic == "auto", _key(prefix, "entropic"), self.entropic,
                "allowed: true, false, auto (on S1)")
        check_int(_key(prefix, "entropic_atoms"), self.entropic_atoms, 2)
        check_int(_key(prefix, "entropic_sources"), self.entropic_sources, 2)
        check_number(_key(prefix, "entropic_eps"), self.entropic_eps, positive=True)
        check_bool(_key(prefix, "entropic_network"), self.entropic_network)

    def gain(self, tangent_dim: int) -> float:
        """The input gain on a manifold of this dimension (``auto``: 5 on dimension 1, 1 elsewhere)."""
        if self.input_gain == "auto":
            return AUTO_GAIN_ONE_DIM if tangent_dim == 1 else 1.0
        return float(self.input_gain)

    def body_kwargs(self, tangent_dim: int = 1) -> dict:
        """Keyword arguments of the residual body shared by phi and U, on a manifold of this dimension."""
        return dict(width=self.width, blocks=self.blocks, activation=self.activation,
                    zero_init=self.zero_init, input_gain=self.gain(tangent_dim))


@dataclass
class OptimizerSettings:
    """The optimizer group: alternating Adam on the max-min objective (docs/recipe.md)."""

    name: str = setting("adam", "adam (the only optimizer)")
    lr: float = setting(1e-3, "Adam's learning rate at the start")
    lr_final: float = setting(1e-5, "the learning rate at the end of the schedule")
    schedule: str = setting("cosine", f"learning-rate schedule: {', '.join(SCHEDULES)}")
    betas: Tuple[float, float] = setting((0.9, 0.999), "Adam's betas")
    batch_size: int = setting(64, "batch of the U-steps (and of the phi-step when phi_batch_size is 0)")
    phi_batch_size: int = setting(1024, "batch of the phi-step (0: batch_size)")
    inner_steps: int = setting(10, "U-steps per phi-step")
    iterations: int = setting(8000, "outer (phi) iterations")
    lipschitz_penalty: float = setting(0.0, "weight of E[relu(|grad phi| - diameter)^2] in the phi-step (0: off)")
    ema_decay: float = setting(0.0, "exponential average of the weights used for the maps (0: off)")
    average_from: float = setting(1.0, "uniform average of the iterates after this fraction of the run (1: off)")
    log_every: int = setting(50, "iterations between objective records (history.json, progress bar)")

    def check(self, prefix: str = "optimizer") -> None:
        k = lambda name: _key(prefix, name)  # noqa: E731
        require(self.name == "adam", k("name"), self.name, "allowed: adam")
        check_number(k("lr"), self.lr, positive=True)
        check_number(k("lr_final"), self.lr_final, positive=True)
        require(self.schedule in SCHEDULES, k("schedule"), self.schedule, f"allowed: {', '.join(SCHEDULES)}")
        b = self.betas
        require(isinstance(b, (list, tuple)) and len(b) == 2 and all(is_number(x) and 0 <= x < 1 for x in b),
                k("betas"), b, "two numbers in [0, 1)")
        check_int(k("batch_size"), self.batch_size, 1)
        check_int(k("phi_batch_size"), self.phi_batch_size, 0)
        check_int(k("inner_steps"), self.inner_steps, 1)
        check_int(k("iterations"), self.iterations, 1)
        check_number(k("lipschitz_penalty"), self.lipschitz_penalty, low=0.0, allowed="must be >= 0 (0 disables)")
        check_number(k("ema_decay"), self.ema_decay, low=0.0, high=1.0, high_open=True,
                     allowed="must be in [0, 1) (0 disables averaging)")
        check_number(k("average_from"), self.average_from, low=0.0, high=1.0,
                     allowed="must be in [0, 1] (1 disables tail averaging)")
        check_int(k("log_every"), self.log_every, 1)

    def lr_factor(self, k: int) -> float:
        """Learning-rate multiplier at outer iteration k."""
        if self.schedule == "constant" or self.iterations <= 1:
            return 1.0
        frac = min(k / (self.iterations - 1), 1.0)
        r = self.lr_final / self.lr
        if self.schedule == "exponential":
            return r ** frac
        return r + (1.0 - r) * 0.5 * (1.0 + math.cos(math.pi * frac))  # cosine


@dataclass
class DataSettings:
    """Training samples."""

    n_train: int = setting(100_000, "training samples: drawn from each of P and Q (train), joint samples "
                                    "(x, y) of the conditional map (static filter)")
    held_out: float = setting(0.2, "otm train, distribution=files: the share of each file's rows set aside, at "
                                   "random, for the held-out selection, the forward-map choice and the evaluation; "
                                   "training resamples the rest (0: every row for everything, and metrics.json "
                                   "says the evaluation saw the training rows)")

    def check(self, prefix: str = "data") -> None:
        check_int(_key(prefix, "n_train"), self.n_train, 2)
        check_number(_key(prefix, "held_out"), self.held_out, low=0.0, high=0.9)


@dataclass
class TransportEvalSettings:
    """`otm train`'s evaluation: energy distances, costs and map errors against exact references."""

    n: int = setting(2000, "fresh samples for the energy distances and costs")
    n_exact: int = setting(2000, "sample size of the exact LP reference (manifolds without a fast solver)")
    n_reference: int = setting(1_000_000, "sample size of a fast exact solver (S1: circle quantiles)")
    repeats: int = setting(5, "independent draws averaged for each energy distance and its noise floor")
    trajectory_steps: int = setting(21, "points along each plotted geodesic")
    every: int = setting(0, "score held-out samples every this many iterations and keep the best iterate "
                            "(0: keep the last)")
    select_from: float = setting(0.5, "the held-out selection starts at this fraction of the run")

    def check(self, prefix: str = "eval") -> None:
        for name in ("n", "n_exact", "n_reference", "trajectory_steps"):
            check_int(_key(prefix, name), getattr(self, name), 2)
        check_int(_key(prefix, "repeats"), self.repeats, 1)
        check_int(_key(prefix, "every"), self.every, 0)
        check_number(_key(prefix, "select_from"), self.select_from, low=0.0, high=1.0)


#: `map.forward`'s choices: the paper's map, the semi-discrete map (plain or refined on U), the exact map
#: between large samples (manifolds with a fast exact solver), or the best
FORWARD_MAPS = ("auto", "gradient", "semi_discrete", "semi_discrete_refined", "empirical")


@dataclass
class MapSettings:
    """`otm train`'s forward map (otm.transport.semi_discrete; docs/accuracy.md measures them)."""

    forward: str = setting("gradient", "gradient: T = exp(-grad phi), the paper's (the learned map; phi has an "
                                       "entropic part where network.entropic puts one, docs/map-benchmark.md); "
                                       "the estimators, kept as baselines: semi_discrete: the c-transform "
                                       "argmin over target atoms, which can jump where the map splits; "
                                       "semi_discrete_refined: moved off the atoms by Newton on U; empirical: "
                                       "the exact optimal map between map.empirical_samples draws of P and Q, "
                                       "where the manifold has a fast exact solver (otm.transport.exact_solvers: the circle); "
                                       "auto: of all these, the one with the lowest forward energy distance on "
                                       "held-out samples")
    atoms: int = setting(2048, "target training samples the semi-discrete map lands on (at most data.n_train)")
    sources: int = setting(8192, "source training samples its potential is balanced on, an exact LP of "
                                 "sources x atoms (at most data.n_train)")
    refine_steps: int = setting(4, "Newton steps of semi_discrete_refined")
    empirical_samples: int = setting(1_000_000, "fresh draws of each of P and Q that the empirical map is exact "
                                                "between (its own seed)")

    def check(self, prefix: str = "map") -> None:
        require(self.forward in FORWARD_MAPS, _key(prefix, "forward"), self.forward,
                f"must be one of {', '.join(FORWARD_MAPS)}")
        check_int(_key(prefix, "atoms"), self.atoms, 2)
        check_int(_key(prefix, "sources"), self.sources, 2)
        check_int(_key(prefix, "refine_steps"), self.refine_steps, 1)
        check_int(_key(prefix, "empirical_samples"), self.empirical_samples, 2)

    def builds(self, family: str) -> bool:
        """Whether the run builds the forward maps of ``family`` (semi_discrete: both its variants)."""
        return self.forward == "auto" or self.forward.startswith(family)


@dataclass
class FilterEvalSettings:
    """`otm filter`'s evaluation against the exact posterior."""

    repeats: int = setting(5, "independent pairs averaged for each energy-distance noise floor")
    mode_radius: float = setting(0.5, "geodesic radius around a consistent state that counts as near it")
    every: int = setting(250, "static filter: score the map against the exact posterior every this many "
                              "iterations (0: at the end only)")
    sir_budgets: bool = setting(False, "static: also score importance sampling with as many prior draws as the "
                                       "OT map simulated, and with as many as fit in its training time (metrics "
                                       "ed_sir_equal_simulations_ratio, ed_sir_equal_time_ratio)")
    ed_particles: int = setting(4000, "dynamic, at filter.ed_ticks: each filter's energy distance to the exact "
                                      "posterior is taken on at most this many of its particles (a random "
                                      "subset of larger ensembles) and as many exact draws, so its cost does not "
                                      "grow with filter.particles")

    def check(self, prefix: str = "eval") -> None:
        check_int(_key(prefix, "repeats"), self.repeats, 1)
        check_number(_key(prefix, "mode_radius"), self.mode_radius, positive=True)
        check_int(_key(prefix, "every"), self.every, 0)
        check_int(_key(prefix, "ed_particles"), self.ed_particles, 2)
        check_bool(_key(prefix, "sir_budgets"), self.sir_budgets)


@dataclass
class ModelSettings:
    """The keys every filtering model has (conf/model/<name>.yaml). A model kind's own keys are a
    subclass of this next to its class (``otm/filtering/models/<kind>.py``)."""

    name: str = setting("s1_static", "the model's name (its YAML file)")
    kind: str = setting("circle_range", "the registered model class (otm.filtering.MODELS): circle_range, "
                                        "torus_range, pose_range, rotation, linear_gaussian, se2_localization, ...")
    mode: str = setting("static", "static: one observation; dynamic: a sequence of steps")
    noise_std: float = setting(0.1, "observation noise std")
    y: Any = setting(None, "the observation (a list, one number per observed value); null: a true state "
                           "is drawn from the prior (seeded) and observed. Static mode only")
    exact: Dict[str, int] = setting({}, "sizes of the exact reference posterior (keys depend on the model)")

    #: the keys of ``exact`` the model's reference needs (a kind sets them)
    exact_keys = ()
    #: the modes the kind has
    modes = FILTER_MODES

    @property
    def dynamic(self) -> bool:
        return self.mode == "dynamic"

    def check(self, prefix: str = "model") -> None:
        """The common keys; a kind's subclass adds its own checks."""
        k = lambda name: _key(prefix, name)  # noqa: E731
        require(self.mode in self.modes, k("mode"), self.mode, f"allowed for model.kind={self.kind}: "
                                                              f"{', '.join(self.modes)}")
        check_number(k("noise_std"), self.noise_std, positive=True)
        require(isinstance(self.exact, dict), k("exact"), self.exact,
                f"must hold {', '.join(self.exact_keys) or 'nothing'}")
        for name, v in self.exact.items():
            require(name in self.exact_keys, k(f"exact.{name}"), v,
                    f"unknown key, allowed: {', '.join(self.exact_keys) or 'none (no exact reference)'}")
            check_int(k(f"exact.{name}"), v, 2)
        if self.dynamic:
            require(self.y is None, k("y"), self.y,
                    "must be null in dynamic mode (every simulation draws its own truth and observations)")
        else:
            for name in self.exact_keys:
                require(name in self.exact, k(f"exact.{name}"), None, "missing (the exact reference's size)")


@dataclass
class FilterSettings:
    """The ``filter`` keys: the filters' particles, the static map's stages and, in dynamic mode, the
    filters to run and the sequential OT filter's schedule."""

    particles: int = setting(2000, "particles of every filter (static: prior particles mapped to the "
                                   "posterior and weighted by SIR; dynamic: each filter's ensemble, on which "
                                   "the OT map trains at every step)")
    stages: int = setting(1, "static: tempering stages; the likelihood splits into `stages` factors L^(1/stages) "
                             "(Gaussian noise std times sqrt(stages)), each a conditional map trained on the last "
                             "stage's particles, so no one map contracts the prior to the whole posterior; 1: the "
                             "paper's single map")
    localise: float = setting(1.0, "train the map on the (state, reading) pairs whose reading is among this "
                                   "fraction of simulated readings nearest the observation, and move draws of those "
                                   "states: a prior already moved towards the posterior, with the same posterior "
                                   "(about n / localise simulations per n pairs; dynamic: prior draws propagated "
                                   "from the last update's particles); 1: the whole prior (the paper's)")
    fresh_draws: bool = setting(False, "dynamic: train each update's map on fresh draws of the filter's prior (a random "
                                       "particle of the last update propagated through the inputs since, one reading "
                                       "each) and move n of them, instead of the particles with obs_per_particle "
                                       "readings each; always so with localise < 1")
    localise_side: float = setting(0.25, "dynamic, with localise < 1: a run whose kept readings leave less than this "
                                         "share on one side of the measurement (in any component) draws again, "
                                         "keeping the nearest of all its draws, so the map need not extrapolate "
                                         "to a measurement in their tail (at most 32 rounds); 0: never")
    gate: float = setting(0.0, "dynamic, ot, gaussian and enkf_gated: a robust gate for readings with outliers; "
                               "each measurement component's innovation is clipped at this many robust std "
                               "(1.4826 x the median absolute deviation of its simulated readings) from their "
                               "median, and the gain (the Gaussian part's, or enkf_gated's, which also clips "
                               "each member's reading) is fitted on the simulated pairs inside the gate "
                               "(otm.filtering.gating); 0: no gate")
    steps: int = setting(20, "dynamic: time steps per simulation")
    simulations: int = setting(10, "dynamic: independent simulations averaged for the MSE (the paper's 10)")
    filters: List[str] = setting(["ot", "enkf", "sir"], "dynamic: the filters to run, all on the same runs "
                                                        "(otm.filtering.FILTERS: ot, abc, gaussian, sir, sir_reg, "
                                                        "sir_always, sir_product, enkf, enkf_gated, abc_smc, "
                                                        "iekf, exact, gibbs_reference, gibbs_reference_long, "
                                                        "smc_reference)")
    reference_particles: int = setting(100_000, "dynamic, smc_reference (a reference where no exact filter exists): "
                                                "its particles")
    reference_moves: int = setting(5, "dynamic, smc_reference: Metropolis sweeps at every tempering stage")
    reference_chains: int = setting(1000, "dynamic, gibbs_reference (the reference of coupled angles): its Gibbs "
                                          "chains per run, each one posterior draw")
    reference_sweeps: int = setting(1, "dynamic, gibbs_reference: Gibbs sweeps over the angles' paths at every "
                                       "measurement")
    reference_cells: int = setting(128, "dynamic, gibbs_reference: grid cells per angle of its path draws")
    reference_anneal: bool = setting(False, "dynamic, gibbs_reference: at filter.ed_ticks (those it is scored at) "
                                            "draw the chains afresh by annealing the model's coupling from 0, "
                                            "so that the sign patterns of coupled angles carry their weights")
    reference_from: Optional[str] = setting(None, "dynamic: an earlier run (its folder or reference.pt) with the "
                                                  "same seed, model and reference settings: its reference's recorded "
                                                  "draws stand in for running the reference again (equal-compute "
                                                  "reruns on the same simulations); null: run it")
    ess_threshold: float = setting(0.5, "dynamic, sir and sir_reg: resample when the effective sample size falls "
                                        "below this fraction of filter.particles")
    sir_bandwidth: float = setting(1.0, "dynamic, sir_reg: the kernel jitter after resampling, in units of the "
                                        "Gaussian kernel's optimal bandwidth (4 / (N (d + 2)))^(1 / (d + 4))")
    abc_smc_keep: float = setting(0.5, "dynamic, abc_smc: each stage's tolerance keeps this share of the particles "
                                       "(the quantile of their readings' distances to the measurement)")
    abc_smc_moves: int = setting(1, "dynamic, abc_smc: Metropolis-Hastings moves of every particle at each stage")
    abc_smc_min_accept: float = setting(0.1, "dynamic, abc_smc: a run's stages stop once its moves accept less "
                                             "than this share")
    abc_smc_stages: int = setting(10, "dynamic, abc_smc: the most stages at one measurement")
    u_assumed: Dict[str, float] = setting({}, "dynamic: setup name -> the constant input the filters are told "
                                              "instead of the model's (one run of every filter per setup, same "
                                              "truths); empty: one setup with the model's own inputs")
    iterations_first: int = setting(1000, "dynamic: training iterations at the first step (fresh networks), and at "
                                          "every step without warm_start; warm-started steps train "
                                          "optimizer.iterations")
    lr_warm: float = setting(2e-4, "dynamic: Adam's learning rate at the warm-started steps")
    warm_start: bool = setting(True, "dynamic: later steps start from the previous step's networks")
    train_every: int = setting(1, "dynamic, with warm_start: the OT filter trains its networks at the first "
                                  "update and at every train_every-th update after it; the updates between "
                                  "reuse the last trained networks (an amortised map: with gaussian_part its "
                                  "Gaussian part is refitted and the correction checked at every update)")
    obs_per_particle: int = setting(30, "dynamic: simulated observations per particle in each step's "
                                        "training pairs")
    recentre: bool = setting(False, "dynamic: standardise the networks' inputs (embedded particles and "
                                    "simulated observations) on each update's particles, so a warm start "
                                    "carries over wherever the particles have moved")
    ed_ticks: List[int] = setting([1, 5, 10, 20], "dynamic, with the exact filter among filter.filters: the "
                                                  "ticks at which every particle filter's energy distance to "
                                                  "exact posterior draws is measured (ticks past filter.steps "
                                                  "are skipped)")
    gaussian_part: bool = setting(False, "dynamic: the OT filter's U is the Gaussian OT map of each update's "
                                         "particles and simulated observations (fitted in closed form) plus "
                                         "the network, which learns what the Gaussian map misses")
    check_calibration: bool = setting(True, "dynamic, with gaussian_part: the check of each run's correction also "
                                            "scores held-out prior draws under the particles moved at their readings "
                                            "(Dawid-Sebastiani: spread and error together), and drops a correction "
                                            "that scores worse than the Gaussian map alone")
    check_margin: float = setting(1.0, "dynamic, with check_calibration: a correction is kept only where its mean "
                                       "score beats the Gaussian map's by this many standard errors of the held-out "
                                       "pairs' paired differences (the one-standard-error rule: the simpler map "
                                       "unless the pairs show otherwise); 0: any improvement")
    innovation: bool = setting(False, "dynamic: the OT filter's networks also read the innovation y - h(x) of each "
                                      "point (h: the model's noiseless reading; the EnKF's term), so a map near the "
                                      "posterior is close to linear in what they read")

    def check(self, prefix: str = "filter", dynamic: bool = False) -> None:
        k = lambda name: _key(prefix, name)  # noqa: E731
        check_int(k("particles"), self.particles, 2)
        check_number(k("localise"), self.localise, low=0.0, high=1.0, positive=True)
        if not dynamic:
            check_int(k("stages"), self.stages, 1, 64)
            require(self.stages == 1 or self.localise == 1.0, k("stages"), self.stages,
                    f"must be 1 while {k('localise')}={self.localise}: tempered stages start from the whole "
                    f"prior, so add {k('localise')}=1 to temper")
            require(self.reference_from is None, k("reference_from"), self.reference_from,
                    "must be null in static mode (it replays a dynamic run's reference filter)")
            return
        check_int(k("steps"), self.steps, 1)
        check_int(k("simulations"), self.simulations, 1)
        fl = self.filters
        # which names exist is the filter registry's to say, where the filters are built
        require(isinstance(fl, (list, tuple)) and len(fl) > 0 and all(isinstance(f, str) for f in fl)
                and len(set(fl)) == len(fl), k("filters"), fl, "a list of distinct filter names")
        ua = self.u_assumed
        require(isinstance(ua, dict) and all(is_number(v) for v in ua.values()), k("u_assumed"),
                ua, "must map setup names to the input the filters assume, e.g. {known: 0.1, unknown: 0.0}")
        for name in ua:
            require(isinstance(name, str) and name.isidentifier(), k("u_assumed"), ua,
                    f"setup name {name!r} must be an identifier (letters, digits, _)")
        check_number(k("ess_threshold"), self.ess_threshold, low=0.0, high=1.0,
                     allowed="must lie in [0, 1] (a fraction of the particles; 1: resample at every update)")
        check_number(k("sir_bandwidth"), self.sir_bandwidth, positive=True)
        check_number(k("abc_smc_keep"), self.abc_smc_keep, high=1.0, positive=True, high_open=True,
                     allowed="must lie in (0, 1) (the share of the particles a stage keeps)")
        check_int(k("abc_smc_moves"), self.abc_smc_moves, 1)
        check_number(k("abc_smc_min_accept"), self.abc_smc_min_accept, low=0.0, high=1.0,
                     allowed="must lie in [0, 1] (a share of the moves)")
        check_int(k("abc_smc_stages"), self.abc_smc_stages, 1)
        check_int(k("reference_particles"), self.reference_particles, 2)
        check_int(k("reference_chains"), self.reference_chains, 2)
        check_int(k("reference_sweeps"), self.reference_sweeps, 1)
        check_bool(k("reference_anneal"), self.reference_anneal)
        check_int(k("reference_cells"), self.reference_cells, 16)
        check_int(k("reference_moves"), self.reference_moves, 1)
        require(self.reference_from is None or isinstance(self.reference_from, str), k("reference_from"),
                self.reference_from, "must be null or the path of an earlier run")
        check_number(k("gate"), self.gate, low=0.0, allowed="must be >= 0 (robust std; 0: no gate)")
        check_number(k("localise_side"), self.localise_side, low=0.0, high=0.5,
                     allowed="must lie in [0, 0.5] (a share of the kept readings; 0: no redraws)")
        check_int(k("iterations_first"), self.iterations_first, 1)
        check_number(k("lr_warm"), self.lr_warm, positive=True)
        check_bool(k("warm_start"), self.warm_start)
        check_int(k("train_every"), self.train_every, 1)
        require(self.train_every == 1 or self.warm_start, k("train_every"), self.train_every,
                f"must be 1 while {k('warm_start')}=false: without a warm start every update trains afresh")
        check_int(k("obs_per_particle"), self.obs_per_particle, 1)
        check_bool(k("recentre"), self.recentre)
        check_bool(k("gaussian_part"), self.gaussian_part)
        check_bool(k("check_calibration"), self.check_calibration)
        check_number(k("check_margin"), self.check_margin, low=0.0, allowed="must be >= 0 (standard errors)")
        check_bool(k("fresh_draws"), self.fresh_draws)
        check_bool(k("innovation"), self.innovation)
        require(isinstance(self.ed_ticks, (list, tuple)) and all(is_int(t) and t >= 1 for t in self.ed_ticks),
                k("ed_ticks"), self.ed_ticks, "a list of ticks >= 1")


# ---- the two commands --------------------------------------------------------------------


@dataclass
class RunSettings:
    """Keys every command shares."""

    seed: int = setting(0, "seeds every random stream of the run")
    title: Optional[str] = setting(None, "figure title; null: each plot's default")
    device: str = setting("cpu", "cpu | cuda (refused without a GPU) | auto (cuda when available)")
    threads: int = setting(1, "torch CPU threads; 1 is fastest for width-32 networks (0: torch's default)")
    compile: Any = setting("auto", "torch.compile the training steps: true | false | auto (runs of 2000 "
                                   "outer iterations or more)")
    resume: Optional[str] = setting(None, "a run folder to continue: resume=outputs/2026-12-14/10-00-00")
    force: bool = setting(False, "with resume=: evaluate a finished run again")
    checkpoint_every: int = setting(500, "outer iterations between checkpoints (0: only at the end)")
    figures: bool = setting(True, "draw the run's figures; false: metrics, arrays and checkpoints only (sweeps, "
                                  "benchmark runs)")

    def check_run(self) -> None:
        check_int("seed", self.seed)
        require(self.title is None or isinstance(self.title, str), "title", self.title, "must be null or a string")
        require(self.device in DEVICES, "device", self.device, f"allowed: {', '.join(DEVICES)}")
        check_int("threads", self.threads, 0)
        require(isinstance(self.compile, bool) or self.compile == "auto", "compile", self.compile,
                "allowed: true, false, auto (compile runs of 2000 outer iterations or more)")
        check_int("checkpoint_every", self.checkpoint_every, 0)
        check_bool("force", self.force)
        check_bool("figures", self.figures)


def resolve_device(value: str) -> str:
    """``device``: cpu, cuda (refused where torch sees no GPU) or auto (cuda when available, else cpu)."""
    require(value in DEVICES, "device", value, f"allowed: {', '.join(DEVICES)}")
    import torch

    if value == "auto":
        picked = "cuda" if torch.cuda.is_available() else "cpu"
        logging.getLogger(__name__).info("device=auto: using %s (torch.cuda.is_available() is %s)", picked,
                                         picked == "cuda")
        return picked
    if value == "cuda" and not torch.cuda.is_available():
        raise ConfigError("device=cuda: torch.cuda.is_available() is False on this machine "
                          f"(torch {torch.__version__}); use device=cpu or device=auto")
    return value


def _check_batches(opt: OptimizerSettings, n: int, what: str) -> None:
    for name in ("batch_size", "phi_batch_size"):
        require(getattr(opt, name) <= n, f"optimizer.{name}", getattr(opt, name), f"must be <= {what}={n}")


@dataclass
class TrainConfig(RunSettings):
    """`otm train`: learn the OT map between two distributions on a manifold."""

    manifold: ManifoldSettings = field(default_factory=ManifoldSettings)
    network: NetworkSettings = field(default_factory=NetworkSettings)
    data: DataSettings = field(default_factory=DataSettings)
    distribution: DistributionSettings = field(default_factory=DistributionSettings)
    optimizer: OptimizerSettings = field(default_factory=OptimizerSettings)
    eval: TransportEvalSettings = field(default_factory=TransportEvalSettings)
    map: MapSettings = field(default_factory=MapSettings)

    def check(self) -> "TrainConfig":
        self.check_run()
        for name in ("manifold", "network", "optimizer", "data", "eval", "map"):
            getattr(self, name).check(name)
        _check_batches(self.optimizer, self.data.n_train, "data.n_train")
        return self


def filter_optimizer() -> OptimizerSettings:
    """The filter's optimizer defaults: the phi-step takes batch_size (the dynamic filter trains on
    its 1000 particles, and the static maps were measured this way)."""
    return OptimizerSettings(phi_batch_size=0)


@dataclass
class FilterConfig(RunSettings):
    """`otm filter`: sample posteriors with conditional transport maps.

    ``model`` is the model kind's own settings (a :class:`ModelSettings` subclass, typed where its
    YAML names the kind's schema) or, for a model that brings no schema into the config, a mapping
    that :func:`otm.filtering.model_settings` types by its ``kind``.
    """

    network: NetworkSettings = field(default_factory=filter_network)
    data: DataSettings = field(default_factory=DataSettings)
    # untyped here: the model's YAML brings its kind's schema (or :func:`otm.filtering.model_settings` types it)
    model: Any = field(default_factory=dict, metadata={"schema": ModelSettings})
    optimizer: OptimizerSettings = field(default_factory=filter_optimizer)
    eval: FilterEvalSettings = field(default_factory=FilterEvalSettings)
    filter: FilterSettings = field(default_factory=FilterSettings)

    @property
    def dynamic(self) -> bool:
        mode = self.model.get("mode") if isinstance(self.model, dict) else self.model.mode
        return mode == "dynamic"

    def check(self) -> "FilterConfig":
        """Every group's checks; the model's own where it is typed (a mapping is checked once typed)."""
        self.check_run()
        for name in ("network", "optimizer", "eval"):
            getattr(self, name).check(name)
        if isinstance(self.model, ModelSettings):
            self.model.check("model")
        self.filter.check("filter", dynamic=self.dynamic)
        if self.dynamic:
            # each update trains on particles x obs_per_particle pairs
            _check_batches(self.optimizer, self.filter.particles * self.filter.obs_per_particle,
                           "filter.particles x filter.obs_per_particle")
        else:
            self.data.check("data")
            _check_batches(self.optimizer, self.data.n_train, "data.n_train")
        return self


#: command -> its settings class (the schema of conf/<command>.yaml)
COMMANDS: dict[str, type] = {"train": TrainConfig, "filter": FilterConfig}


def per_dims(dim, per, base) -> int:
    """``base`` for every ``per`` dimensions begun: base * ceil(dim / per), at least base.

    A config's rule for a size that grows with the problem's dimension, as
    ``${otm.per_dims:${model.dim},8,100}`` (100 for d <= 8, 200 for 9 <= d <= 16, ...).
    """
    for name, v in (("per", per), ("base", base)):
        require(is_int(v) and v >= 1, f"otm.per_dims {name}", v, "must be an integer >= 1")
    # a bad dim gives base: the dimension's own key then fails its check, naming itself
    return base * max(1, math.ceil(dim / per)) if is_int(dim) else base


def if_zero(value, then, otherwise):
    """``then`` where ``value`` is 0, else ``otherwise``: a config's choice that follows a number, as
    ``${otm.if_zero:${model.coupling},exact,gibbs_reference}`` (the exact filter only without coupling)."""
    return then if value == 0 else otherwise


def register() -> None:
    """Store the schemas in Hydra's ConfigStore (conf/<command>.yaml lists ``<command>_schema`` first)
    and the configs' resolvers (``otm.per_dims``, ``otm.if_zero``)."""
    from hydra.core.config_store import ConfigStore
    from omegaconf import OmegaConf

    OmegaConf.register_new_resolver("otm.per_dims", per_dims, replace=True)
    OmegaConf.register_new_resolver("otm.if_zero", if_zero, replace=True)
    cs = ConfigStore.instance()
    for command, cls in COMMANDS.items():
        cs.store(name=f"{command}_schema", node=cls)


def from_config_node(node, cls: type, prefix: str = "") -> Any:
    """``node`` (a DictConfig or a plain mapping) as an instance of the settings dataclass ``cls``,
    unchecked; an unknown key or a wrong type raises ConfigError naming the key (under ``prefix``)."""
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    try:
        merged = OmegaConf.merge(OmegaConf.structured(cls), node)
        if "hydra" in merged:
            merged = OmegaConf.masked_copy(merged, [k for k in merged if k != "hydra"])
        return OmegaConf.to_object(merged)
    except OmegaConfBaseException as e:
        key = getattr(e, "full_key", None)
        key = _key(prefix, key) if key else (prefix or "config")
        raise ConfigError(f"{key}: {str(e).splitlines()[0]}") from e


def from_config(cfg, cls: type) -> Any:
    """The typed, checked settings of a composed config (a DictConfig or a plain mapping)."""
    return from_config_node(cfg, cls).check()


def describe(cls: type, prefix: str = "") -> list[tuple[str, str, str]]:
    """(key, default, meaning) for every key of a settings class, nested groups flattened."""
    rows = []
    defaults = cls()
    for f in fields(cls):
        value = getattr(defaults, f.name)
        key = _key(prefix, f.name)
        if "schema" in f.metadata:
            value = f.metadata["schema"]()
        if is_dataclass(value):
            rows.extend(_describe_instance(value, key))
        else:
            rows.append((key, _yaml(value), f.metadata.get("help", "")))
    return rows


def _describe_instance(obj, prefix: str) -> list[tuple[str, str, str]]:
    return [(_key(prefix, f.name), _yaml(getattr(obj, f.name)), f.metadata.get("help", "")) for f in fields(obj)]


def describe_subclass(cls: type, base: type, prefix: str) -> list[tuple[str, str, str]]:
    """(key, default, meaning) of the keys ``cls`` adds to ``base`` or gives another default (a model kind's)."""
    mine, theirs = cls(), base()
    names = {f.name for f in fields(base)}
    return [(_key(prefix, f.name), _yaml(getattr(mine, f.name)), f.metadata.get("help", "")) for f in fields(cls)
            if f.name not in names or getattr(mine, f.name) != getattr(theirs, f.name)]


def _yaml(value) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, tuple):
        value = list(value)
    return str(value)
