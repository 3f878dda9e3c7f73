"""A reference posterior for coupled angles: a tempered SMC over particle paths whose moves draw each
angle's whole path exactly, given the others, on a grid.

For a state of d angles, each moving as theta_i' = mean_i(theta) + xi_i with xi_i ~ N(0, process_std^2)
wrapped, and each read by its own sensor, the posterior of one angle's path theta_{0:t, k} given the
other angles' paths is a hidden Markov chain on the circle: its own reading and the moves of the
angles whose mean depends on it at every tick (unary terms), its own move between ticks (a pairwise
term). Forward filtering on ``n_grid`` cells and backward sampling draw that path exactly up to the
grid, every mode of it included. Angles that share no term of the path density (no one moves with
another, no two move a third) are drawn together, from one evaluation of the means at every cell.

At every measurement the chains' paths, extended by one propagation, take the new reading in
tempering stages (p(y | x)^beta, each step of beta keeping half the effective sample size), are
resampled systematically at each stage and moved: between stages the last two states of every angle,
at beta = 1 every angle's whole path, ``sweeps`` times, each sweep followed by Metropolis moves that
apply the model's path symmetry (``path_mirror``: for a range sensor, theta -> -theta carried back
along the path at the walk's velocity) to blocks of neighbouring angles. The Gibbs draws mix each
angle given the others; where the coupling locks neighbours together, the mirror moves flip them
together, and the tempering keeps the modes' weights from resting on a few chains.

Where the coupling freezes the sign patterns of neighbouring angles (each reading alone cannot tell
theta from -theta), those moves do not carry chains between patterns, and the patterns' weights rest on
the chains' ancestry. At the ``anneal_ticks`` the chains are therefore drawn afresh by annealing the
coupling: exact draws of the paths with the angles uncoupled (one sweep of the model's
``with_coupling(0)``), then the coupling raised by steps that keep ``ANNEAL_ESS`` of the chains' weight
(the worst run's), the chains resampled and swept at each. While the coupling is weak, the Gibbs draws
move chains between patterns freely; as it grows the weights shift by small steps.

With independent angles one sweep draws the path posterior exactly, so the check against the product
grid filter tests the grid, the likelihoods and the moves; with coupling, tests/test_gibbs_reference.py
checks it against an exact joint grid filter of two angles, and `make scaling-filter` ("The reference")
against a run of itself with twice the chains and sweeps (``gibbs_reference_long``).

A model opts in with :class:`PathGibbsModel`'s hooks; the prior of every angle is uniform (as the exact
grid filter's).
"""

from __future__ import annotations

import math

import torch

from otm import stopping
from otm.filtering.sequential import ParticleFilter
from otm.filtering.sir import resample_indices, take
from otm.filtering.smc_reference import MAX_STAGES, next_tempering_step
from otm.manifolds.circle import TWO_PI, angle_diff, wrap_angle

#: chains of one run moved together: bounds the (runs, chains x cells, angles) slices in memory
CHUNK = 256
#: the share of the chains' effective sample size each step of the annealed coupling keeps
ANNEAL_ESS = 0.8
#: at most this many steps of the annealed coupling (a guard; the steps are adaptive)
ANNEAL_STAGES = 500


class PathGibbsModel:
    """The hooks :class:`PathGibbsFilter` needs (a model class implements them; no base class needed)."""

    #: the number of angles of the state; its points are the angles, (..., gibbs_angles)
    gibbs_angles: int = 1
    #: the std of every angle's wrapped-normal process noise
    process_std: float = 0.1

    def transition_mean(self, x_prev: torch.Tensor, u: torch.Tensor | None) -> torch.Tensor:
        """Every angle's next value before its noise, x_prev (K, n, d), u (K, input_dim): (K, n, d)."""
        raise NotImplementedError

    def angle_log_likelihoods(self, y: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """log p(y_i | theta_i) of each angle's own reading: (K, n, d) for points (K, n, d), y (K, d)."""
        raise NotImplementedError

    # optional: the annealed rebuild (``anneal_ticks``)
    def with_coupling(self, scale: float) -> "PathGibbsModel":
        """The model with its coupling times ``scale`` in [0, 1]: at 0 no angle's move depends on another's."""
        raise NotImplementedError

    # optional: the mirror moves
    def path_mirror(self, path: torch.Tensor, inputs: list) -> torch.Tensor:
        """An involution of paths (K, C, T + 1, d), applied angle by angle, that maps a path onto another
        mode of the posterior (for a range sensor: the last state theta -> -theta, the earlier ones such
        that the path moves as the original does); ``inputs``: the T inputs between the states."""
        raise NotImplementedError


def _has_hooks(model) -> bool:
    return isinstance(getattr(model, "gibbs_angles", None), int) and isinstance(
        getattr(model, "process_std", None), float) and all(
        callable(getattr(model, h, None)) for h in ("transition_mean", "angle_log_likelihoods"))


def wrapped_normal_log(diff: torch.Tensor, std: float) -> torch.Tensor:
    """log WN(0, std^2) at angle differences: the nearest image alone, exact to round-off for std < 0.5."""
    z = angle_diff(diff, torch.zeros((), dtype=diff.dtype)) / std
    return -0.5 * z * z - math.log(std * math.sqrt(2.0 * math.pi))


class PathGibbsFilter(ParticleFilter):
    """The reference: ``particles`` chains per run over the paths, ``sweeps`` Gibbs sweeps over the angles
    at every measurement once its tempering reaches the reading, each angle's path drawn on ``n_grid``
    cells. The paths hold their last ``window`` + 1 states and, past that many ticks, the state before
    them as a fixed anchor (memory and time per tick stay bounded in long runs). At the ticks
    ``anneal_ticks`` (at most ``window``) the chains are drawn afresh by annealing the coupling."""

    name = "gibbs_reference"
    state_keys = (*ParticleFilter.state_keys, "path", "inputs", "readings", "stages", "anchored", "tick",
                  "anneal_stages")

    def __init__(self, particles: int, sweeps: int = 1, n_grid: int = 128, window: int = 64,
                 anneal_ticks=()):
        super().__init__(particles)
        self.sweeps, self.n_grid, self.window = int(sweeps), int(n_grid), int(window)
        self.anneal_ticks = sorted({int(t) for t in anneal_ticks})
        if self.anneal_ticks and self.anneal_ticks[-1] > self.window:
            raise ValueError(f"the annealed rebuild draws whole paths: its ticks must be <= window ({self.window}), "
                             f"got {self.anneal_ticks}")
        self.path: torch.Tensor | None = None
        self.inputs: list = []
        self.readings: list = []

    def supports(self, model):
        if not _has_hooks(model) or model.process_std >= 0.5:
            return ("the Gibbs path reference needs a state of angles with wrapped-normal process noise (std < 0.5) "
                    "and a reading per angle: the model's gibbs_angles, process_std, transition_mean and "
                    "angle_log_likelihoods (otm.filtering.gibbs_reference)")
        if self.anneal_ticks and not callable(getattr(model, "with_coupling", None)):
            return ("the annealed rebuild (anneal_ticks) needs the model's with_coupling(scale) "
                    "(otm.filtering.gibbs_reference.PathGibbsModel)")
        return None

    def memory_needs(self, model, runs):
        # the paths, and one chunk's messages (cells x window, float64) and mean evaluations
        d, g = model.gibbs_angles, self.n_grid
        paths = 2 * runs * self.n * (self.window + 2) * d * 8
        widest = max(len(c) for c in self._classes(self._dependents(model)))
        chunk = runs * (CHUNK // widest + 1) * g * (2 * self.window * widest + 3 * d) * 8
        return [("filter.reference_chains", self.n, paths + chunk)]

    def start(self, model, sim, generator, prior_generator=None):
        super().start(model, sim, generator, prior_generator)
        self.path = self.x.double().unsqueeze(2)                                  # (K, M, 1, d)
        self.inputs, self.readings, self.stages, self.anchored = [], [], [], False
        self.tick, self.anneal_stages = 0, {}
        g = self.n_grid
        self.cells = torch.arange(g, dtype=torch.float64) * (TWO_PI / g)
        kern = wrapped_normal_log(self.cells, model.process_std)
        self.kernel_fft = torch.fft.rfft(torch.softmax(kern, -1))
        self.dependents = self._dependents(model)
        self.classes = self._classes(self.dependents)
        self.blocks = self._blocks(self.dependents) if callable(getattr(model, "path_mirror", None)) else []

    @staticmethod
    def _dependents(model) -> list[torch.Tensor]:
        """For every angle k the other angles whose mean moves with it (probed at random states)."""
        d = model.gibbs_angles
        probe = torch.rand(1, 4, d, dtype=torch.float64, generator=torch.Generator().manual_seed(0)) * TWO_PI
        base = model.transition_mean(probe, None)
        out = []
        for k in range(d):
            moved = probe.clone()
            moved[..., k] += 0.37
            changed = (angle_diff(model.transition_mean(moved, None), base).abs() > 1e-12).any(1)[0]
            changed[k] = False
            out.append(torch.nonzero(changed).flatten())
        return out

    def predict(self, u):
        super().predict(u)
        self.tick += 1
        self.path = torch.cat([self.path, self.x.double().unsqueeze(2)], 2)
        self.inputs.append(u)
        self.readings.append(None)
        if self.path.shape[2] > self.window + 2:
            # the moves reach the last window + 1 states; the one before stays as their anchor, older ones go
            self.path, self.inputs, self.readings = self.path[:, :, 1:], self.inputs[1:], self.readings[1:]
            self.anchored = True

    def update(self, y):
        self.readings[-1] = y
        k, m, t1, d = self.path.shape
        # each state's reading's log-likelihood at every cell, every angle: (K, G, d) or None
        cells = self.cells[None, :, None].expand(k, self.n_grid, d)
        self._lik = [None] + [None if r is None else self.model.angle_log_likelihoods(r, cells).double()
                              for r in self.readings]
        # tempering: the new reading enters as p(y | x)^beta, beta rising by steps that keep half the chains'
        # weight (the chains resampled systematically at each), so that no one resampling collapses them
        # onto a few paths; between steps the last two states move, at beta = 1 the whole paths
        self.beta = torch.zeros(k, dtype=torch.float64)
        stages = 0
        while bool((self.beta < 1).any()) and stages < MAX_STAGES:
            loglik = self.model.angle_log_likelihoods(y, self.path[:, :, -1]).double().sum(-1)
            beta = (self.beta + next_tempering_step(loglik, self.beta, 0.5)).clamp_max(1.0)
            self.path = take(self.path, resample_indices((beta - self.beta)[:, None] * loglik, self.generator))
            self.beta = beta
            stages += 1
            final = bool((beta >= 1).all())
            self._move(sweeps=self.sweeps if final else 1, window=self.window if final else 1, mirror=final)
        self.stages.append(stages)
        # the chains' weights at every stage, the grid's tables, and the mirror moves' path densities
        self.count("likelihoods", m * stages + self.n_grid * len(self.readings)
                   + m * self.sweeps * len(self.blocks) * len(self.readings))
        if self.tick in self.anneal_ticks:
            self._anneal()
        self.x = self.path[:, :, -1].to(torch.get_default_dtype())

    def _anneal(self) -> None:
        """The chains drawn afresh: exact path draws of the uncoupled angles, then the coupling raised to
        the model's by adaptive steps (each keeps ``ANNEAL_ESS`` of every run's effective sample size), the
        chains resampled systematically and moved (``sweeps`` sweeps, the mirror moves) at each."""
        full, m = self.model, self.path.shape[1]

        def log_density(scale):
            self.model = full.with_coupling(scale)
            return self._path_log_density(self.path)

        def ess(logw):
            w = torch.softmax(logw, -1)
            return float((1.0 / (w * w).sum(-1)).min())

        scale, stages = 0.0, 0
        try:
            self.model = full.with_coupling(0.0)
            # uncoupled, each angle's path is independent of the others': one sweep draws them exactly
            self._move(sweeps=1, window=self.window, mirror=False)
            while scale < 1.0 and stages < ANNEAL_STAGES:
                now = log_density(scale)
                lo, hi = scale, 1.0
                if ess(log_density(hi) - now) < ANNEAL_ESS * m:
                    for _ in range(30):      # bisection for the largest step that keeps the share
                        mid = 0.5 * (lo + hi)
                        lo, hi = (mid, hi) if ess(log_density(mid) - now) >= ANNEAL_ESS * m else (lo, mid)
                    hi = hi if lo == scale else lo
                logw = log_density(hi) - now
                self.path = take(self.path, resample_indices(logw, self.generator))
                scale, stages = hi, stages + 1
                self.model = full.with_coupling(scale)
                self._move(sweeps=self.sweeps, window=self.window, mirror=True)
                self.count("likelihoods", 32 * m * len(self.readings))
        finally:
            self.model = full
        self.anneal_stages[self.tick] = stages

    def _move(self, sweeps: int, window: int, mirror: bool) -> None:
        """``sweeps`` Gibbs sweeps over the angles, each angle's last ``window`` + 1 states drawn, then (with
        ``mirror``) the mirror moves; chunk by chunk of the chains."""
        chunks = []
        # a chunk's messages grow with the widest class: as many chains as keep them at CHUNK chains' worth
        width = CHUNK // max(len(c) for c in self.classes) + 1
        for lo in range(0, self.path.shape[1], width):
            p = self.path[:, lo:lo + width].clone()
            for _ in range(sweeps):
                for c in torch.randperm(len(self.classes), generator=self.generator).tolist():
                    stopping.check()
                    self._draw_angle_paths(p, self.classes[c], window)
                if mirror:
                    self._mirror_moves(p)
            chunks.append(p)
        self.path = torch.cat(chunks, 1)

    def _path_log_density(self, p: torch.Tensor) -> torch.Tensor:
        """log of the path posterior up to a constant, for the chains' paths p (K, C, T + 1, d): (K, C)."""
        # the moves' density as the path draws take it (the nearest image), so both kinds of move keep one target
        m, out = self.model, 0.0
        for s in range(p.shape[2] - 1):
            mean = m.transition_mean(p[:, :, s], self.inputs[s]).double()
            out = out + wrapped_normal_log(p[:, :, s + 1] - mean, m.process_std).sum(-1)
            if self.readings[s] is not None:
                out = out + m.angle_log_likelihoods(self.readings[s], p[:, :, s + 1]).double().sum(-1)
        return out

    def _mirror_moves(self, p: torch.Tensor) -> None:
        """Metropolis moves that apply the model's path symmetry (``path_mirror``, an involution) to a block
        of angles, in place: the blocks are the balls of every radius around every angle in the graph of
        which angles' moves depend on which. Where the coupling locks neighbours together, no one angle's
        path can flip alone; a block can."""
        if not self.blocks:
            return
        current = self._path_log_density(p)
        first = int(self.anchored)            # an anchor state stays
        for block in self.blocks:
            mirrored = self.model.path_mirror(p[:, :, first:], self.inputs[first:])
            prop = p.clone()
            prop[:, :, first:, block] = mirrored[..., block].to(p.dtype)
            cand = self._path_log_density(prop)
            accept = torch.rand(current.shape, generator=self.generator, dtype=torch.float64).log() < cand - current
            p[accept] = prop[accept]
            current = torch.where(accept, cand, current)

    @staticmethod
    def _classes(dependents: list[torch.Tensor]) -> list[torch.Tensor]:
        """The angles in classes that share no term of the path density: no angle of a class moves with
        another's value, and no two move one angle's mean. Given the rest, a class's paths are independent,
        so one evaluation of the means at every cell serves all of them, and their draws are exact together.
        A greedy colouring, the fewest classes over a few orders of the angles."""
        d = len(dependents)
        near = [set(x.tolist()) for x in dependents]
        conflict = [set() for _ in range(d)]
        for k in range(d):
            for j in range(d):
                if j != k and (j in near[k] or k in near[j] or near[k] & near[j]):
                    conflict[k].add(j)
        gen = torch.Generator().manual_seed(0)
        orders = [list(range(d))] + [torch.randperm(d, generator=gen).tolist() for _ in range(16)]
        best = None
        for order in orders:
            colour: dict[int, int] = {}
            for k in order:
                taken = {colour[j] for j in conflict[k] if j in colour}
                colour[k] = min(c for c in range(d) if c not in taken)
            n = max(colour.values()) + 1
            if best is None or n < len(best):
                best = [sorted(k for k in range(d) if colour[k] == c) for c in range(n)]
        return [torch.tensor(c) for c in best]

    @staticmethod
    def _blocks(dependents: list[torch.Tensor]) -> list[torch.Tensor]:
        """The balls {j : dist(k, j) <= r} of the dependence graph, every centre k and radius r, distinct."""
        d = len(dependents)
        adj = [set(x.tolist()) for x in dependents]
        for k in range(d):
            for j in adj[k]:
                adj[j].add(k)
        balls = []
        for k in range(d):
            ball, frontier = {k}, {k}
            while True:
                if sorted(ball) not in balls:
                    balls.append(sorted(ball))
                frontier = {j for i in frontier for j in adj[i]} - ball
                if not frontier:
                    break
                ball |= frontier
        return [torch.tensor(b) for b in balls]

    def _slice_terms(self, p: torch.Tensor, angles: torch.Tensor, s: int):
        """At state s of the chains' paths p (K, C, T + 1, d), for each of a class's ``angles`` (a) set to
        every cell: its own mean at s + 1 (K, C, a, G) and the log-density of its dependents' moves to s + 1
        (K, C, a, G). The class's angles share no dependent, so all of them are set at once."""
        kk, c, _, d = p.shape
        g = self.n_grid
        # in single precision: the means' round-off (~1e-7 rad) is far below a cell
        x = p[:, :, s].float().unsqueeze(2).expand(kk, c, g, d).clone()
        x[..., angles] = self.cells.float()[:, None]
        u = self.inputs[s]
        mean = self.model.transition_mean(x.reshape(kk, c * g, d), None if u is None else u.float())
        mean = mean.reshape(kk, c, g, d)
        deps = torch.cat([self.dependents[k] for k in angles.tolist()])     # disjoint within a class
        owner = torch.zeros(len(deps), len(angles), dtype=torch.float64)     # owner[j, i]: deps[j] moves with angles[i]
        owner[torch.arange(len(deps)), torch.repeat_interleave(
            torch.arange(len(angles)), torch.tensor([len(self.dependents[k]) for k in angles.tolist()]))] = 1.0
        nxt = p[:, :, s + 1, deps].unsqueeze(2)
        unary = wrapped_normal_log(nxt - mean[..., deps].double(), self.model.process_std) @ owner  # (K, C, G, a)
        return mean[..., angles].double().transpose(-1, -2), unary.transpose(-1, -2)

    def _draw_angle_paths(self, p: torch.Tensor, angles: torch.Tensor, window: int) -> None:
        """Replace the paths of a class's ``angles`` (a) in the chains p (K, C, T + 1, d) by draws of their
        conditional (forward filtering on the cells, backward sampling), in place."""
        kk, c, t1, _ = p.shape
        a = len(angles)
        g, std, dx = self.n_grid, self.model.process_std, TWO_PI / self.n_grid
        s0 = max(int(self.anchored), t1 - 1 - window)
        alphas, means = [], []
        for s in range(s0, t1):
            logp = torch.zeros(kk, c, a, g, dtype=torch.float64)
            if self._lik[s] is not None:     # the last reading tempered (beta)
                lik = self._lik[s][:, None, :, angles].transpose(-1, -2)
                logp = logp + (lik * self.beta[:, None, None, None] if s == t1 - 1 else lik)
            if s > s0:
                logp = logp + self._push(alphas[-1], means[-1]).clamp_min(1e-300).log()
            elif s0 > 0:       # the state before the window stays: its move into the window
                start = self.model.transition_mean(p[:, :, s0 - 1], self.inputs[s0 - 1]).double()[..., angles]
                logp = logp + wrapped_normal_log(self.cells - start[..., None], std)
            if s < t1 - 1:
                mean, unary = self._slice_terms(p, angles, s)
                logp = logp + unary
                means.append(mean)
            alphas.append(torch.softmax(logp, -1))
        # backward sampling, each state uniform in its cell
        new = [self._in_cell(self._draw_cell(alphas[-1]), dx)]
        for s in range(t1 - 2, s0 - 1, -1):
            w = alphas[s - s0].clamp_min(1e-300).log() + wrapped_normal_log(new[-1][..., None] - means[s - s0], std)
            new.append(self._in_cell(self._draw_cell(torch.softmax(w, -1)), dx))
        p[:, :, s0:, angles] = torch.stack(new[::-1], 2)

    def _draw_cell(self, prob: torch.Tensor) -> torch.Tensor:
        """One cell per chain from its probabilities (..., G), by the inverse of their running sum."""
        cdf = prob.cumsum(-1)
        u = torch.rand(prob.shape[:-1], generator=self.generator, dtype=prob.dtype)[..., None] * cdf[..., -1:]
        return torch.searchsorted(cdf, u).squeeze(-1).clamp_max(prob.shape[-1] - 1)

    def _in_cell(self, idx: torch.Tensor, dx: float) -> torch.Tensor:
        jitter = torch.rand(idx.shape, generator=self.generator, dtype=torch.float64) - 0.5
        return wrap_angle((idx.double() + jitter) * dx)

    def _push(self, alpha: torch.Tensor, mean: torch.Tensor) -> torch.Tensor:
        """The next state's predictive on the cells: each cell's mass put at its mean (split linearly between
        the two cells around it), then spread by the wrapped-normal noise (a circular convolution)."""
        g = self.n_grid
        q = wrap_angle(mean) * (g / TWO_PI)
        lo = torch.floor(q)
        frac = q - lo
        lo = lo.long() % g
        out = torch.zeros_like(alpha)
        out.scatter_add_(-1, lo, alpha * (1.0 - frac))
        out.scatter_add_(-1, (lo + 1) % g, alpha * frac)
        return torch.fft.irfft(torch.fft.rfft(out, dim=-1) * self.kernel_fft, n=g, dim=-1)

    @property
    def diagnostics(self):
        return {"sweeps": self.sweeps, "n_grid": self.n_grid, "window": self.window, "stages": self.stages,
                "anneal_stages": self.anneal_stages}
