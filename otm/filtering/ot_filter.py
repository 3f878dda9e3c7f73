"""The sequential OT filter (Al-Jarrah et al. 2023): a conditional transport map trained at every update.

At each measurement the filter trains, for every run at once (one stacked network, each run its
own weights), the conditional map of eq. max-min-OT-FPF on its current particles paired with
observations simulated through the model, and moves the particles with T(x, y) = exp_x(-U(x, y))
at the run's real measurement. Later updates warm-start from the previous networks. With
``filter.train_every`` = k > 1 the map is amortised: the networks train at the first update and at
every k-th after it, and the updates between reuse them as they stand (with ``gaussian_part``, on
that update's refitted Gaussian map, their correction checked against it).

With ``filter.localise`` < 1 the training pairs come from the localised prior (as the static
filter's :class:`~otm.filtering.conditional.LocalisedPrior`): fresh prior draws, each the
propagation of a particle of the last update through the inputs since, of which the fraction
``localise`` whose simulated readings lie nearest the measurement are kept. The map then moves
draws of that localised prior, which already lean towards the posterior.
"""

from __future__ import annotations

import copy
import logging
import math
from contextlib import contextmanager
from dataclasses import replace

import torch

from otm.filtering.conditional import ConditionalMap
from otm.filtering.gating import ReadingGate
from otm.filtering.state_space import StateSpaceModel
from otm.filtering.sequential import ParticleFilter
from otm.metrics import dawid_sebastiani_scores, energy_distance_gaps
from otm.networks import build_networks
from otm.networks.fields import sym_sqrt
from otm.transport.trainer import Trainer, TrainData

log = logging.getLogger(__name__)

#: the most rounds of prior draws one localised update makes per run (the first included)
LOCALISE_ROUNDS = 32
#: the most held-out pairs per run on which the Gaussian part's check compares the two maps: its
#: pairwise distances grow as the square, and 512 pairs resolve the failures it is there to catch
CHECK_PAIRS = 512
#: the held-out states the calibration check scores (at most; a quarter of the particles where they are
#: the training states), each under a cloud of CALIBRATION_CLOUD particles moved at its reading: pairs x
#: cloud map evaluations a run, twice (64 x 256 added about a quarter to the S1 filter's time)
CALIBRATION_PAIRS = 32
CALIBRATION_CLOUD = 128


def _take(t: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """t[k, idx[k, j]] for runs k and indices j: (K, J, *rest) from t (K, M, *rest)."""
    return t[torch.arange(t.shape[0])[:, None], idx]


@contextmanager
def quiet(name: str):
    """Raise a logger to WARNING for the duration (the trainer's per-fit line, once per update, is noise here)."""
    logger = logging.getLogger(name)
    old = logger.level
    logger.setLevel(logging.WARNING)
    try:
        yield
    finally:
        logger.setLevel(old)


def gaussian_conditional_map(manifold, x: torch.Tensor, y: torch.Tensor, weights: torch.Tensor | None = None):
    """The OT map of the Gaussian fit to joint pairs (x, y): per run (base, A, B, y_bar, c, v_bar, P).

    In the manifold's chart v = chart_log_base(x) at each run's mean point: the prior N(v_bar, P) goes to the
    Gaussian posterior N(v_bar + B (y - y_bar), P_y), B = C_vy C_yy^-1, P_y = P - B C_yv, by the
    Brenier map v -> A v + B (y - y_bar) + c with A = P^-1/2 (P^1/2 P_y P^1/2)^1/2 P^-1/2 and
    c = (I - A) v_bar. x (K, N, *point), y (K, N, m), float64 inside. ``weights`` (K, N) of 0 and 1 (a
    :class:`~otm.filtering.gating.ReadingGate`'s): the regression of v on y (B, y_bar and the posterior mean)
    on the pairs weighted 1 only; the prior N(v_bar, P) stays that of all pairs.
    """
    base = manifold.mean(x)
    v = manifold.chart_log(base.unsqueeze(1).expand_as(x), x).double()
    yd = y.double()
    n, d = v.shape[1], v.shape[-1]
    vm = v.mean(1)
    dv = v - vm[:, None]
    p_vv = dv.transpose(1, 2) @ dv / (n - 1)
    w = torch.ones(v.shape[:2], dtype=torch.float64, device=v.device) if weights is None else weights.to(v)
    sw = w.sum(1)
    vw = vm if weights is None else (w[..., None] * v).sum(1) / sw[:, None]
    ym = yd.mean(1) if weights is None else (w[..., None] * yd).sum(1) / sw[:, None]
    dvw, dy = (v - vw[:, None]) * w[..., None], yd - ym[:, None]
    p_vy = dvw.transpose(1, 2) @ dy / (sw - 1)[:, None, None]
    p_yy = (dy * w[..., None]).transpose(1, 2) @ dy / (sw - 1)[:, None, None]
    # a component no pair varies (a saturated reading): it carries no information
    flat = p_yy.diagonal(dim1=-2, dim2=-1) <= 1e-12 * p_yy.diagonal(dim1=-2, dim2=-1).amax(-1, keepdim=True)
    p_yy = p_yy + torch.diag_embed(flat.double())
    gain = torch.linalg.solve(p_yy, p_vy.transpose(1, 2)).transpose(1, 2)          # (K, d, m)
    eye = torch.eye(d, dtype=torch.float64, device=v.device)
    reg = 1e-9 * p_vv.diagonal(dim1=-2, dim2=-1).mean(-1)[:, None, None] * eye
    p = p_vv + reg
    p_y = p - gain @ p_vy.transpose(1, 2)
    p_y = 0.5 * (p_y + p_y.transpose(1, 2)) + reg
    half, ihalf = sym_sqrt(p), sym_sqrt(p, inverse=True)
    a = ihalf @ sym_sqrt(half @ p_y @ half) @ ihalf
    # the posterior mean is v_w + B (y - y_bar): the weighted pairs' regression (v_w = v_bar unweighted)
    c = ((eye - a) @ vm[..., None]).squeeze(-1) + (vw - vm)
    return base, a, gain, ym, c, vm, p


def calibration_gaps(manifold, field, cloud, x, y, generator) -> torch.Tensor:
    """Per run and held-out pair (K, P'), the Dawid-Sebastiani score of the held-out state x (K, P, *point)
    under ``CALIBRATION_CLOUD`` of the particles ``cloud`` (K, N, *point) mapped at the state's reading y
    (K, P, m) by exp(-field), less that under the same particles mapped by the field's Gaussian part alone
    (``field.gaussian_field``); the first P' = ``CALIBRATION_PAIRS`` pairs, each mapped cloud's Gaussian fit
    in the chart. > 0 on average: the correction scores worse (too narrow for its errors, too wide, or off)."""
    k, p = x.shape[0], min(CALIBRATION_PAIRS, x.shape[1])
    s = min(CALIBRATION_CLOUD, cloud.shape[1])
    pick = torch.argsort(torch.rand(cloud.shape[:2], generator=generator), dim=1)[:, :s].to(cloud.device)
    cloud = _take(cloud, pick)
    shape = cloud.shape[2:]
    src = cloud.unsqueeze(1).expand(k, p, *cloud.shape[1:]).reshape(k, p * s, *shape)
    at = y[:, :p].unsqueeze(2).expand(k, p, s, y.shape[-1]).reshape(k, p * s, y.shape[-1])
    truth = x[:, :p].reshape(k * p, *shape)
    scores = []
    with torch.no_grad():
        for f in (field, field.gaussian_field):
            pushed = manifold.exp(src, -f(src, at)).reshape(k * p, s, *shape)
            scores.append(dawid_sebastiani_scores(manifold, pushed, truth).reshape(k, p))
    return scores[0] - scores[1]


class OTFilter(ParticleFilter):
    """Particles moved by a conditional OT map trained on them at every update.

    ``network`` and ``optimizer`` are :class:`~otm.settings.NetworkSettings` and
    :class:`~otm.settings.OptimizerSettings` (the later updates' iterations); ``settings`` are the
    ``filter`` keys, :class:`~otm.settings.FilterSettings` (``iterations_first``, ``lr_warm``,
    ``warm_start``, ``obs_per_particle``, ``localise``, ...). ``seed`` seeds the networks and the training of every update.
    """

    name = "ot"

    def __init__(self, particles: int, network, optimizer, settings, seed: int = 0, device="cpu",
                 compile: bool = False):
        super().__init__(particles)
        self.network, self.opt, self.settings = network, optimizer, settings
        self.seed, self.device, self.compile = int(seed), torch.device(device), bool(compile)
        self.updates = self.dropped = self.checked = self.simulations = self.redrawn = self.gated_updates = 0
        self.gate_clipped = 0.0
        self.anchor, self.inputs = None, []
        # per run, whether its correction is zero (dropped by the check since the networks last trained)
        self.zeroed = None

    def supports(self, model):
        if self.settings.innovation and type(model).h is StateSpaceModel.h:
            return "filter.innovation needs the model's noiseless reading h (the networks read y - h(x))"
        return None

    @property
    def localised(self) -> bool:
        return self.settings.localise < 1.0

    @property
    def redraws(self) -> bool:
        """Whether the training pairs are fresh prior draws (``fresh_draws`` or ``localise`` < 1)."""
        return self.localised or self.settings.fresh_draws

    state_keys = (*ParticleFilter.state_keys, "anchor", "inputs", "updates", "dropped", "checked", "simulations",
                  "redrawn", "gated_updates", "gate_clipped", "zeroed")

    def start(self, model, sim, generator, prior_generator=None):
        super().start(model, sim, generator, prior_generator)
        self.phi = self.field = None
        self.updates = self.dropped = self.checked = self.simulations = self.redrawn = self.gated_updates = 0
        self.gate_clipped = 0.0
        self.anchor, self.inputs, self.zeroed = self.x, [], None

    def state_dict(self) -> dict:
        out = super().state_dict()
        out["networks"] = None if self.phi is None else {"phi": copy.deepcopy(self.phi.state_dict()),
                                                         "field": copy.deepcopy(self.field.state_dict())}
        return out

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        nets = state.get("networks")
        if nets is None:
            self.phi = self.field = None
            return
        self.phi, self.field = self._networks(0)
        self.phi.load_state_dict(nets["phi"])
        self.field.load_state_dict(nets["field"])

    def memory_needs(self, model, runs):
        # the training pairs: particles x obs_per_particle per run, drawn from pairs / localise
        # simulations when localised (the draws, their readings and distances, kept and redrawn)
        s = self.settings
        pairs = self.n * s.obs_per_particle + (self.n if s.gaussian_part else 0)
        draws = pairs / s.localise if self.localised else pairs
        row = 8 * (max(1, math.prod(model.manifold.point_shape)) + model.obs_dim + 1)
        key, value = (("filter.localise", s.localise) if self.localised else
                      ("filter.obs_per_particle", s.obs_per_particle))
        return [*super().memory_needs(model, runs), (key, value, 4 * runs * (draws + pairs) * row)]

    def _networks(self, seed: int):
        """Fresh stacked networks (phi, U) of every run, as this filter's settings shape them."""
        s, model = self.settings, self.model
        return build_networks(model.manifold, self.network, seed, self.device, cond_dim=model.obs_dim,
                              runs=self.x.shape[0], standardise_state=s.recentre, affine_part=s.gaussian_part,
                              reading=model.h if s.innovation else None)

    def predict(self, u):
        if self.redraws:
            # the last update's particles and the inputs since: fresh prior draws re-propagate them
            self.inputs.append(u)
        super().predict(u)

    def training_pairs(self, y, g, check: bool = True):
        """(states, readings) of the training pairs (K, n obs_per_particle, ...), the particles to move,
        and the Gaussian check's held-out (states, readings, calibration); readings None: the check draws
        them; calibration (training states, held-out states, their readings) for ``check_calibration``
        (and ``check``: the filters that run no check hold none out).

        The particles: every particle with ``obs_per_particle`` independent readings, moving the
        particles themselves; with ``check_calibration`` a few particles sit out the training, so that
        the calibration check scores states no training saw. Fresh draws (``fresh_draws``, or
        ``localise`` < 1): :meth:`localised_pairs`, in random order, moving the first n of them; a
        further n held out for the Gaussian check (``gaussian_part``).
        """
        s, model = self.settings, self.model
        calibrate = check and s.gaussian_part and s.check_calibration
        if not self.redraws:
            train, calibration = self.x, None
            if calibrate:
                held = min(CALIBRATION_PAIRS, self.n // 4)
                order = torch.argsort(torch.rand(self.x.shape[:2], generator=g), dim=1)
                train, states = _take(self.x, order[:, held:]), _take(self.x, order[:, :held])
                self.count("readings", held)
                calibration = (train, states, model.observe(states, g))
            x = train.repeat_interleave(s.obs_per_particle, dim=1)
            self.count("readings", x.shape[1])
            return x, model.observe(x, g), self.x, (self.x, None, calibration)
        pairs = self.n * s.obs_per_particle + (self.n if s.gaussian_part else 0)
        x, yy = self.localised_pairs(y, pairs, g)
        order = torch.argsort(torch.rand(x.shape[:2], generator=g), dim=1)
        x, yy = _take(x, order), _take(yy, order)
        held_out = None
        if s.gaussian_part:
            states, readings = x[:, -self.n:], yy[:, -self.n:]
            x, yy = x[:, :-self.n], yy[:, :-self.n]
            held_out = (states, readings, (x[:, :self.n], states, readings) if calibrate else None)
        return x, yy, x[:, :self.n], held_out

    def localised_pairs(self, y, pairs: int, g):
        """The ``pairs`` prior draws (state, reading) per run whose readings lie nearest y.

        ``pairs / localise`` draws per run, each a random particle of the last update propagated
        through the inputs since and observed (with ``localise`` = 1: ``pairs`` draws, all kept);
        distances in prior-predictive std units per component.
        Where y lies in the tail of the readings, the nearest ones sit on one side of it and the map
        would have to extrapolate to y: such a run draws ``pairs / localise`` more, up to
        ``LOCALISE_ROUNDS`` times in all, keeping the nearest of everything drawn, until at least
        the share ``localise_side`` of its kept readings lies on either side of y in every component.
        Selecting on the readings alone keeps P(x | y) for every pair kept.
        """
        model, anchor, s = self.model, self.anchor, self.settings
        runs = anchor.shape[0]
        draws = max(math.ceil(pairs / s.localise - 1e-6), pairs)   # 1e-6: 1500 / 0.3 is 5000.000000000001

        def simulate(idx):
            parents = torch.randint(anchor.shape[1], (idx.numel(), draws), generator=g)
            x = _take(anchor[idx], parents)
            for u in self.inputs:
                x = model.propagate(x, None if u is None else u[idx], g)
            # per run: the runs drawing again share the cost of the round among all runs
            share = idx.numel() / runs
            self.count("propagations", draws * len(self.inputs) * share)
            self.count("readings", draws * share)
            return x, model.observe(x, g)

        def nearest(x, yy, idx):
            dist = ((yy - y[idx].to(yy)[:, None]) / scale[idx]).norm(dim=-1)
            keep = torch.topk(dist, pairs, dim=1, largest=False, sorted=False).indices
            return _take(x, keep), _take(yy, keep)

        every = torch.arange(runs)
        x, yy = simulate(every)
        if not self.localised:
            self.simulations += draws
            return x, yy
        scale = yy.std(1, keepdim=True).clamp_min(1e-12)
        x, yy = nearest(x, yy, every)
        done = torch.full((runs,), draws)
        for _ in range(LOCALISE_ROUNDS - 1):
            below = (yy < y.to(yy)[:, None]).double().mean(1)
            short = torch.nonzero((torch.minimum(below, 1 - below) < s.localise_side).any(-1)).flatten()
            if short.numel() == 0:
                break
            xn, yn = simulate(short)
            x[short], yy[short] = nearest(torch.cat([x[short], xn], 1), torch.cat([yy[short], yn], 1), short)
            done[short] += draws
        self.simulations += int(done.sum()) / runs
        self.redrawn += int((done > draws).sum())
        return x, yy

    def _update_generator(self) -> torch.Generator:
        """A generator for one update, seeded from the filter's own (so a resumed run draws the same)."""
        return torch.Generator().manual_seed(int(torch.randint(2 ** 62, (), generator=self.generator)))

    def update(self, y):
        s, model = self.settings, self.model
        fresh = self.phi is None or not s.warm_start
        g = self._update_generator()
        if fresh:
            self.phi, self.field = self._networks(int(torch.randint(2 ** 31, (), generator=g)))
        # obs_per_particle readings per particle: with one, phi can fit the particular noise draws
        # of the pairs and the map over-contracts the particles
        x, yy, moving, held_out = self.training_pairs(y, g)
        gate, y = self.gated(x, yy, y)
        if s.gaussian_part:
            gauss = gaussian_conditional_map(model.manifold, x.to(self.device), yy.to(self.device),
                                             None if gate is None else gate.weights)
            for net in (self.phi, self.field):
                net.set_affine_part(*gauss)
        if fresh or s.recentre:
            for net in (self.phi, self.field):
                net.standardise_condition(yy.to(self.device))
                if s.recentre:
                    net.standardise_state(moving.to(self.device))
        dev = self.device
        if fresh or self.updates % s.train_every == 0:
            networks = self.train(x, yy, fresh, g)
            self.zeroed = torch.zeros(x.shape[0], dtype=torch.bool)
        else:
            networks = (self.phi, self.field)   # amortised: the last trained networks, as they stand
        if s.gaussian_part:
            self.check_correction(networks, g, *held_out)
        self.x = ConditionalMap(model.manifold, *networks).apply(moving.to(dev), y.to(dev)).to(self.x.device)
        self.anchor, self.inputs = self.x, []
        self.updates += 1

    def train(self, x, yy, fresh: bool, g) -> tuple:
        """Train the networks on the pairs (x, yy) (``filter.iterations_first`` when fresh, else
        ``optimizer.iterations`` at ``filter.lr_warm``); the (phi, U) that map."""
        dev = self.device
        perm = torch.argsort(torch.rand(x.shape[:2], generator=g), dim=1)  # one permutation per run
        q_cond = torch.gather(yy, 1, perm.unsqueeze(-1).expand_as(yy))
        data = TrainData(p=x.to(dev), q=x.to(dev), p_cond=yy.to(dev), q_cond=q_cond.to(dev))
        opt = replace(self.opt, iterations=self.settings.iterations_first if fresh else self.opt.iterations)
        if not fresh:
            # a fresh Adam's first steps move every weight by ~lr whatever its gradient; at the first
            # update's lr that shakes a fitted map more than one measurement moves it
            opt = replace(opt, lr=self.settings.lr_warm, lr_final=min(opt.lr_final, self.settings.lr_warm))
        seed = int(torch.randint(2 ** 31, (), generator=g))
        if self.compile and self.updates == 0:
            log.info("OT filter: training steps through torch.compile (the first update compiles; inductor "
                     "caches on disk)")
        with quiet("otm.transport.trainer"):
            trainer = Trainer(self.model.manifold, self.phi, self.field, opt, seed=seed, device=dev,
                              compile=self.compile)
            trainer.fit(data, progress=False)
        return trainer.eval_networks

    def gated(self, x, yy, y):
        """The update's :class:`~otm.filtering.gating.ReadingGate` (``filter.gate`` > 0) of the training
        pairs (x, yy), refined on the states' chart coordinates, and the measurement clipped by it;
        without a gate, None and the measurement as it is."""
        if not self.settings.gate:
            return None, y
        m = self.model.manifold
        v = m.chart_log(m.mean(x).unsqueeze(1).expand_as(x), x)
        gate = ReadingGate.fit(yy, self.settings.gate).refine(v, yy)
        self.gate_clipped += gate.clipped_share(y)
        self.gated_updates += 1
        return gate, gate.clip(y)

    def check_correction(self, networks, generator, x, y_joint=None, calibration=None) -> None:
        """Keep each run's learned correction only where it beats the Gaussian map alone on held-out pairs.

        Fresh pairs (at most ``CHECK_PAIRS`` a run): joint (x, y) and independent (x, y~) with y~
        permuted; the energy distance between the pushed independent pairs (T(x, y~), y~) and the joint
        pairs, on standardised [embed(x), y], for the map with and without the network. With
        ``calibration`` (training states, held-out states, their readings) also :func:`calibration_gaps`.
        A run whose network does worse on either (an unconverged or diverged max-min game, a correction
        that narrows the particles more than their errors allow, or a reused correction that no longer
        fits) gets a fresh network with a zero output, in phi too, so the next update warm-starts that
        run from the Gaussian saddle point.
        """
        model, m, dev = self.model, self.model.manifold, self.device
        if self.zeroed is not None and bool(self.zeroed.all()):
            # every run's map is its Gaussian part alone until the networks train again: nothing to compare
            self.checked += x.shape[0]
            return
        if x.shape[1] > CHECK_PAIRS:
            keep = torch.argsort(torch.rand(x.shape[:2], generator=generator), dim=1)[:, :CHECK_PAIRS]
            x, y_joint = _take(x, keep), (None if y_joint is None else _take(y_joint, keep))
        given = y_joint is not None   # held-out localised pairs: their readings, permuted, are independent of x
        y_joint = y_joint if given else model.observe(x, generator)
        perm = torch.argsort(torch.rand(x.shape[:2], generator=generator), dim=1)
        y_ind = _take(y_joint if given else model.observe(x, generator), perm)
        x, y_joint, y_ind = x.to(dev), y_joint.to(dev), y_ind.to(dev)
        field = networks[1]
        with torch.no_grad():
            pushed = m.exp(x, -field(x, y_ind))
            gauss = m.exp(x, -field.gaussian_field(x, y_ind))
            target = torch.cat([m.embed(x), y_joint], -1)
            shift, scale = target.mean(1, keepdim=True), target.std(1, keepdim=True).clamp_min(1e-12)

            def features(z):
                return (torch.cat([m.embed(z), y_ind], -1) - shift) / scale

            target = (target - shift) / scale
            worse = energy_distance_gaps(features(pushed), features(gauss), target) > 0
        if calibration is not None:
            # the joint pairs' energy distance, dominated by y, barely sees a cloud too narrow for its errors; the
            # simpler map stays unless the held-out pairs show the correction better by check_margin standard errors
            gaps = calibration_gaps(m, field, *(t.to(dev) for t in calibration), generator)
            se = gaps.std(1) / math.sqrt(gaps.shape[1]) if gaps.shape[1] > 1 else torch.zeros_like(gaps[:, 0])
            worse |= gaps.mean(1) > -self.settings.check_margin * se
        if bool(worse.any()):
            # dict.fromkeys, not a set: the networks draw from the generator in a fixed order
            for net in dict.fromkeys([*networks, self.phi, self.field]):
                net.drop_correction(worse, generator)
        self.zeroed = worse.cpu() if self.zeroed is None else self.zeroed | worse.cpu()
        self.dropped += int(worse.sum())
        self.checked += int(worse.numel())

    @property
    def diagnostics(self):
        out = {"updates": self.updates}
        if self.redraws:
            # prior draws simulated per run (state and reading) over all updates, and the (update, run)
            # pairs that drew again because the observation lay in the tail of the first draws' readings
            out["localise_simulations"] = self.simulations
            out["localise_redrawn"] = self.redrawn
        if self.gated_updates:
            # the share of measurement components the reading gate clipped, over updates, runs and components
            out["gate_clipped"] = self.gate_clipped / self.gated_updates
        if self.checked:
            # the share of (update, run) pairs whose learned correction lost to the Gaussian map
            out["gaussian_kept"] = self.dropped / self.checked
        return out


class ABCFilter(OTFilter):
    """The OT filter's localised prior alone, with no map: at every update the same fresh prior draws
    and the same tolerance (``filter.localise``: the fraction of simulated readings nearest the
    measurement), and the kept states become the particles. It is rejection ABC, and what the OT
    filter's map adds is the difference between the two (``localise`` = 1 keeps every draw: the prior)."""

    name = "abc"

    def supports(self, model):
        return None

    def update(self, y):
        g = self._update_generator()
        _, _, moving, _ = self.training_pairs(y, g, check=False)
        self.x = moving.to(self.x.device)
        self.anchor, self.inputs = self.x, []
        self.updates += 1


class GaussianMapFilter(OTFilter):
    """The OT filter's Gaussian part alone (``filter.gaussian_part`` without the network): each update fits
    the Gaussian OT map of its training pairs in the manifold's chart at the particles' mean and moves the
    particles with it, x -> chart_exp_base(A v + B (y - y_bar) + c). What the network adds over it is the
    difference between this filter and the OT filter."""

    name = "gaussian"

    def supports(self, model):
        return None

    def update(self, y):
        g = self._update_generator()
        x, yy, moving, _ = self.training_pairs(y, g, check=False)
        gate, y = self.gated(x, yy, y)
        m = self.model.manifold
        base, a, gain, ybar, c, _, _ = gaussian_conditional_map(m, x.to(self.device), yy.to(self.device),
                                                                None if gate is None else gate.weights)
        mv = moving.to(self.device)
        v = m.chart_log(base.unsqueeze(1).expand_as(mv), mv).double()
        dy = y.to(self.device).double().reshape(v.shape[0], 1, -1) - ybar.unsqueeze(1)
        w = v @ a.transpose(1, 2) + dy @ gain.transpose(1, 2) + c.unsqueeze(1)
        self.x = m.wrap(m.chart_exp(base.unsqueeze(1).expand_as(mv), w.to(mv.dtype))).to(self.x.device)
        self.anchor, self.inputs = self.x, []
        self.updates += 1
