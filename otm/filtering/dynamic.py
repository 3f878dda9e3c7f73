"""`otm filter`, dynamic mode: the filters of ``filter.filters`` on the same simulated runs.

The sequential OT filter of Al-Jarrah et al. (2023), SIR, EnKF, the invariant EKF and the exact
grid filter on the same truths, inputs and measurements, scored by the model's errors at every
tick, for each setup of ``filter.u_assumed``. :func:`run_dynamic` returns the numbers, the arrays and
the per-tick errors; the command writes them. Nothing here depends on which model runs.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from otm import stopping
from otm.checks import ConfigError
from otm.filtering.filters import reference_of
from otm.filtering.replayed_reference import ReplayedFilter
from otm.filtering.sequential import FilterLoop, LoopInterrupted, ParticleFilter
from otm.filtering.setup import FilterSetup, generator, sub_seed
from otm.filtering.state_space import Simulation
from otm.transport.checkpoint import CheckpointError, check_compatible, load_checkpoint, save_checkpoint

log = logging.getLogger(__name__)


#: the most memory (bytes) a record of the reference's draws may hold; a longer run records none
RECORD_LIMIT = 2 ** 29


def native(x: torch.Tensor) -> np.ndarray:
    """A tensor as a numpy array on the CPU."""
    return x.detach().cpu().numpy()


def simulate_runs(setup: FilterSetup, sims: list[int]) -> Simulation:
    """The simulations ``sims``, each from its own generator, so one does not depend on which others run."""
    parts = [setup.model.simulate(1, setup.settings.filter.steps, generator(setup.seed, "truth", i)) for i in sims]
    cat = (lambda name: None if getattr(parts[0], name) is None else torch.cat([getattr(p, name) for p in parts]))
    return Simulation(truth=cat("truth"), inputs=cat("inputs"), obs_ticks=parts[0].obs_ticks,
                      observations=cat("observations"), prior_mean=cat("prior_mean"), prior_cov=cat("prior_cov"))


def _replayed(replay: dict, sims: list[int], sim: Simulation) -> ReplayedFilter:
    """The recorded reference of the simulations ``sims`` (replay: one setup's record, checked by
    :func:`check_replay`), refused (ConfigError) where their measurements differ from this run's."""
    for j, i in enumerate(sims):
        if not torch.equal(replay["sims"][str(i)]["observations"].to(sim.observations.device), sim.observations[j]):
            raise ConfigError(f"filter.reference_from: simulation {i}'s measurements differ from those of the "
                              f"recorded run")
    return ReplayedFilter(torch.stack([replay["sims"][str(i)]["draws"] for i in sims]), replay.get("costs"))


def simulate(setup: FilterSetup, u_assumed: float | None, sims: list[int], desc: str = "",
             loop_state: dict | None = None, replay: dict | None = None) -> tuple[dict, list[dict], dict]:
    """Simulations ``sims`` side by side: (seconds per filter, one result per simulation, diagnostics).

    Every filter starts from the same prior particles and sees the same inputs and measurements;
    with ``u_assumed`` the filters are told that constant input instead of the model's. Each
    result holds the simulation's truth, inputs and measurements, every filter's point estimate
    at every tick and its squared errors (the model's ``errors``); the first also the particles
    the figures show. ``loop_state`` (a :class:`~otm.filtering.sequential.LoopInterrupted`'s) continues
    the same simulations from the tick where they stopped. With ``replay`` (this setup's part of a
    recorded reference) the reference replays those draws; without, a reference that carries particles
    is recorded (each result's ``reference_draws``).
    """
    sim = simulate_runs(setup, sims)
    seen = sim if u_assumed is None else sim.with_constant_input(u_assumed)
    tag = tuple(sims)
    filters = setup.filters(sub_seed(setup.seed, "networks", *tag))
    gens = {k: generator(setup.seed, k, *tag) for k in filters}
    f = setup.settings.filter
    reference = reference_of(filters)
    if replay is not None and reference is not None:
        filters[reference] = _replayed(replay, sims, sim)
    record = replay is None and isinstance(filters.get(reference), ParticleFilter)
    if record:
        draws = min(filters[reference].n, setup.settings.eval.ed_particles)
        size = (sim.steps + 1) * len(sims) * draws * 8 * max(1, math.prod(setup.manifold.point_shape))
        if size > RECORD_LIMIT:
            log.info("no record of %s for a later run to replay: %d ticks x %d runs x %d draws would hold %.1f GiB",
                     reference, sim.steps + 1, len(sims), draws, size / 2 ** 30)
            record = False
    loop = FilterLoop(setup.model, seen, filters, gens, prior_seed=sub_seed(setup.seed, "particles", *tag),
                      desc=desc or "filter", reference=reference,
                      reference_ticks=[t for t in f.ed_ticks if t <= sim.steps],
                      reference_particles=setup.settings.eval.ed_particles, record_reference=record)
    if loop_state is not None:
        loop.load_state_dict(loop_state)
        log.info("continuing %s at tick %d of %d", desc or "the filters", loop.tick, sim.steps)
    out = loop.run()
    results = []
    for i in range(len(sims)):
        res = {"truth": sim.truth[i], "inputs": None if seen.inputs is None else seen.inputs[i],
               "observations": sim.observations[i], "obs_ticks": sim.obs_ticks,
               "estimates": {k: v[i] for k, v in out.estimates.items()},
               "sq_errors": {k: {e: v[i] for e, v in errs.items()} for k, errs in out.sq_errors.items()},
               "calibration": {k: {c: v[i] for c, v in cs.items()} for k, cs in out.calibration.items()}}
        if out.reference_ed:
            res["ed"] = {k: {int(t): float(v[i]) for t, v in ticks.items()} for k, ticks in out.reference_ed.items()}
            res["ed_floor"] = {k: {int(t): float(v[i]) for t, v in ticks.items()}
                               for k, ticks in out.reference_floor.items()}
        if out.reference_draws is not None:
            res["reference_draws"] = out.reference_draws[i]
        if i == 0:
            res["snapshots"] = out.snapshots
            res["snapshot_ticks"] = out.snapshot_ticks
        results.append(res)
    log.info("filters, %d simulations x %d ticks: %s", len(sims), sim.steps,
             ", ".join(f"{k} {v:.1f} s" for k, v in out.seconds.items()))
    # each filter's seconds (its predict and update calls, every run side by side) next to its costs
    diagnostics = {k: {**v, "wall_s": out.seconds[k]} for k, v in out.diagnostics.items()}
    return out.seconds, results, diagnostics


def _setups(f) -> dict:
    """setup name -> the constant input the filters are told (None: the model's own inputs)."""
    return dict(f.u_assumed) if f.u_assumed else {"default": None}


def _score(model, sims: list[dict]) -> dict:
    """Per-tick mean squared errors over the simulations and their time averages, per filter and error."""
    filters = list(sims[0]["sq_errors"])
    errors = list(sims[0]["sq_errors"][filters[0]])
    labels = model.error_labels
    mse = {k: {e: torch.stack([r["sq_errors"][k][e] for r in sims]).mean(0) for e in errors} for k in filters}
    key = errors[0]
    out = {"errors": errors,
           "mse": {k: mse[k][key].tolist() for k in filters},
           "mse_time_avg": {k: float(mse[k][key].mean()) for k in filters},
           "mse_time_avg_per_simulation": {k: [float(r["sq_errors"][k][key].mean()) for r in sims] for k in filters},
           "rmse": {k: {e: math.sqrt(float(mse[k][e].mean())) * labels.get(e, (e, "", 1.0))[2] for e in errors}
                    for k in filters}}
    a = out["mse_time_avg"]
    if "ot" in filters and "sir" in filters:
        out["ot_over_sir"] = a["ot"] / a["sir"] if a["sir"] > 0 else None
    if "exact" in filters:
        # the exact filter's MSE is the floor no filter beats in expectation
        out["excess_mse_time_avg"] = {k: a[k] - a["exact"] for k in filters if k != "exact"}
    if "ed" in sims[0]:
        def mean_over(key):
            return {k: {t: float(np.mean([r[key][k][t] for r in sims])) for t in ticks}
                    for k, ticks in sims[0][key].items()}
        ed, floor = mean_over("ed"), mean_over("ed_floor")
        out["energy_distance"] = {k: {str(t): v for t, v in ticks.items()} for k, ticks in ed.items()}
        out["ed_floor"] = {k: {str(t): v for t, v in ticks.items()} for k, ticks in floor.items()}
        out["ed_over_floor"] = {k: {str(t): v / floor[k][t] if floor[k][t] > 0 else None for t, v in ticks.items()}
                                for k, ticks in ed.items()}
    out["summary"] = summarise(model, sims, filters, errors)
    return out, mse


def summarise(model, sims: list[dict], filters: list[str], errors: list[str]) -> dict:
    """Per filter, each statistic over the runs with its 95% bootstrap interval (the runs resampled):
    every error's RMS over ticks and runs, the calibration's mean, and the energy distance over its
    floor averaged over the scored ticks; with a reference filter also each error's excess RMS over it
    (a paired interval: the same runs resampled for both)."""
    from otm.metrics import bootstrap_ci

    labels = model.error_labels
    reference = reference_of(filters)
    out = {}
    for k in filters:
        row = {}
        for e in errors:
            scale = labels.get(e, (e, "", 1.0))[2]
            # per run: the time-averaged squared error, in the reported unit (RMS = sqrt of their mean)
            per_run = np.array([float(r["sq_errors"][k][e].mean()) for r in sims]) * scale ** 2
            lo, hi = bootstrap_ci(per_run)
            row[f"{e}_rmse"] = {"value": math.sqrt(per_run.mean()), "ci": [math.sqrt(max(lo, 0.0)),
                                                                          math.sqrt(max(hi, 0.0))],
                                "per_run": per_run.tolist()}
        for c in sims[0].get("calibration", {}).get(k, {}):
            per_run = np.array([float(r["calibration"][k][c].mean()) for r in sims])
            row[c] = {"value": float(per_run.mean()), "ci": list(bootstrap_ci(per_run)), "per_run": per_run.tolist()}
        if "ed" in sims[0] and k in sims[0]["ed"]:
            per_run = np.array([np.mean([r["ed"][k][t] / r["ed_floor"][k][t] for t in r["ed"][k]]) for r in sims])
            row["ed_over_floor"] = {"value": float(per_run.mean()), "ci": list(bootstrap_ci(per_run)),
                                    "per_run": per_run.tolist()}
        out[k] = row
    if reference is not None:
        for k in filters:
            for e in errors:
                scale = labels.get(e, (e, "", 1.0))[2]
                # excess over the reference of each run's RMS error (per run, so the pairing is kept)
                diff = np.array([math.sqrt(float(r["sq_errors"][k][e].mean())) - math.sqrt(float(
                    r["sq_errors"][reference][e].mean())) for r in sims]) * scale
                out[k][f"{e}_excess_over_{reference}"] = {"value": float(diff.mean()), "ci": list(bootstrap_ci(diff)),
                                                          "per_run": diff.tolist()}
    return out


@dataclass
class DynamicResult:
    """What a dynamic run produced: metrics.json's numbers, trajectories.npz's arrays, each filter's
    root mean square errors at every tick (setup -> filter -> error -> (T,), in the reported units), and
    the reference's record that a later run on the same simulations replays (``filter.reference_from``;
    None without a reference that carries particles)."""

    numbers: dict
    arrays: dict[str, np.ndarray]
    rms_per_tick: dict
    reference_record: dict | None = None


def reference_meta(setup: FilterSetup) -> dict:
    """What a recorded reference depends on: a replay must match all of it."""
    cfg, f = setup.settings, setup.settings.filter
    return {"reference": reference_of(f.filters), "seed": setup.seed, "model_config": asdict(cfg.model),
            "steps": f.steps, "ed_ticks": list(f.ed_ticks), "ed_particles": cfg.eval.ed_particles,
            **{k: v for k, v in asdict(f).items() if k.startswith("reference_") and k != "reference_from"}}


def check_replay(setup: FilterSetup, replay: dict) -> None:
    """ConfigError naming ``filter.reference_from`` where a recorded reference does not fit this run: other
    settings it depends on, or a setup it did not record."""
    key, now, then = "filter.reference_from", reference_meta(setup), replay["meta"]
    if now["reference"] is None:
        raise ConfigError(f"{key}: replays a reference, and filter.filters={list(setup.settings.filter.filters)} "
                          f"names none")
    differ = [k for k in now if now[k] != then.get(k)]
    if differ:
        raise ConfigError(f"{key}: recorded with other settings than this run's: " + "; ".join(
            f"{k} {then.get(k)!r} there, {now[k]!r} here" for k in differ))
    for name, u in _setups(setup.settings.filter).items():
        rec = replay["setups"].get(name)
        if rec is None or rec["u_assumed"] != u:
            there = "no such setup" if rec is None else f"its filters told u={rec['u_assumed']}"
            raise ConfigError(f"{key}: has no record of setup {name} with u={u} ({there}; it records "
                              f"{', '.join(sorted(replay['setups']))})")
        missing = [i for i in range(setup.settings.filter.simulations) if str(i) not in rec["sims"]]
        if missing:
            raise ConfigError(f"{key}: records simulations {sorted(map(int, rec['sims']))} of setup {name}, not "
                              f"{missing} (filter.simulations={setup.settings.filter.simulations} here)")


def model_numbers(settings) -> dict:
    """The model kind's own keys and their values (those its settings add to the common ones)."""
    from dataclasses import fields

    from otm.settings import ModelSettings

    common = {f.name for f in fields(ModelSettings)}
    return {f.name: getattr(settings, f.name) for f in fields(settings) if f.name not in common}


def run_dynamic(setup: FilterSetup, checkpoint: Path | None = None, resume: bool = False,
                replay: dict | None = None) -> DynamicResult:
    """Every setup of ``filter.u_assumed``, ``filter.simulations`` runs each; the finished setups are kept
    in ``checkpoint``, from which ``resume`` continues. ``replay``: an earlier run's ``reference_record``
    on the same simulations, whose reference draws stand in for running the reference again."""
    cfg, f, mc, model = setup.settings, setup.settings.filter, setup.settings.model, setup.model
    ckpt = checkpoint
    setups = _setups(f)
    if replay is not None:
        check_replay(setup, replay)
    # everything the finished simulations depend on; more simulations or other setups may be added
    recipe = {k: v for k, v in asdict(f).items() if k not in ("simulations", "u_assumed")}
    meta = {**setup.meta(), "seed": setup.seed, "model_config": asdict(mc), "filter": recipe,
            "optimizer": asdict(cfg.optimizer)}
    done: dict = {name: {} for name in setups}   # setup -> {sim index (str): results}
    diagnostics: dict = {}                       # setup -> what the filters gathered (SIR's ESS, ...)
    partial: dict | None = None                  # the setup a stop cut short: its simulations and loop state
    if resume:
        state = load_checkpoint(ckpt)
        check_compatible(state.get("meta", {}), meta, ckpt)
        if "dynamic" not in state:
            raise CheckpointError(f"{ckpt}: holds no dynamic-filter results")
        for name, sims in state["dynamic"].items():
            if name in done and state.get("u_assumed", {}).get(name) == setups[name]:
                done[name] = {k: v for k, v in sims.items() if int(k) < f.simulations}
                if name in state.get("diagnostics", {}) and len(done[name]) == len(sims):
                    diagnostics[name] = state["diagnostics"][name]
        partial = state.get("partial")
        log.info("resumed from %s: %s simulations done%s", ckpt, {k: len(v) for k, v in done.items()},
                 "" if not partial else f"; setup {partial['setup']} continues at tick {partial['loop']['tick']}")

    def save():
        if ckpt is not None:
            save_checkpoint(ckpt, {"meta": meta, "u_assumed": setups, "dynamic": done, "diagnostics": diagnostics,
                                   "partial": partial})

    t0 = time.perf_counter()
    wall, filter_time = {}, {}
    with stopping.stop_on_signals():
        for j, (name, u) in enumerate(setups.items()):
            todo = [sim for sim in range(f.simulations) if str(sim) not in done[name]]
            if not todo:
                continue
            log.info("setup %s%s: %d simulations side by side [%d/%d]", name,
                     "" if u is None else f" (the filters are told u={u:g})", len(todo), j + 1, len(setups))
            t_setup = time.perf_counter()
            cont = partial if partial is not None and partial["setup"] == name and partial["sims"] == todo else None
            try:
                seconds, results, diag = simulate(setup, u, todo, desc=f"{name} [{j + 1}/{len(setups)}]",
                                                  loop_state=None if cont is None else cont["loop"],
                                                  replay=None if replay is None else replay["setups"][name])
            except LoopInterrupted as e:
                # the finished setups, and this one's state after its last whole tick
                partial = {"setup": name, "sims": todo, "loop": e.state}
                save()
                raise stopping.Interrupted(e.signum, "tick", e.done, saved=ckpt is not None) from None
            partial = None
            wall[name] = time.perf_counter() - t_setup
            filter_time[name] = seconds
            diagnostics[name] = diag
            for sim, res in zip(todo, results):
                done[name][str(sim)] = res
            save()
    wall_total = time.perf_counter() - t0

    numbers: dict = {"model": mc.name, "kind": mc.kind, "manifold": setup.manifold.name, "steps": f.steps,
                     "particles": f.particles, "simulations": f.simulations, "filters": list(f.filters),
                     "noise_std": model.noise_std, "seed": setup.seed,
                     **model_numbers(mc),
                     "iterations_first": f.iterations_first, "iterations": cfg.optimizer.iterations,
                     "lr_warm": f.lr_warm, "warm_start": f.warm_start, "obs_per_particle": f.obs_per_particle,
                     "wall_time_s": wall_total, "setups": {}}
    arrays: dict = {}
    rms_per_tick: dict = {}
    for name, u in setups.items():
        sims = [done[name][str(i)] for i in range(f.simulations)]
        scored, mse = _score(model, sims)
        numbers["setups"][name] = {"u_assumed": u, **scored}
        if name in diagnostics:
            numbers["setups"][name]["diagnostics"] = diagnostics[name]
            # what each filter cost a run: seconds (the runs went side by side: the setup's share) and
            # model work, next to its errors
            numbers["setups"][name]["compute"] = {
                k: {"wall_s_per_run": d.get("wall_s", float("nan")) / f.simulations, **d.get("costs", {})}
                for k, d in diagnostics[name].items()}
        labels = model.error_labels
        rms_per_tick[name] = {k: {e: np.sqrt(native(v)) * labels.get(e, (e, "", 1.0))[2] for e, v in errs.items()}
                              for k, errs in mse.items()}
        first = sims[0]
        snaps = first["snapshots"]
        obs0 = native(first["observations"])
        arrays[f"{name}_true"] = native(first["truth"])
        arrays[f"{name}_obs"] = obs0[:, 0] if obs0.shape[-1] == 1 else obs0
        arrays[f"{name}_snapshot_ticks"] = np.asarray(first["snapshot_ticks"])
        for k in f.filters:
            arrays[f"{name}_{k}"] = native(snaps[k])
            arrays[f"{name}_mse_{k}"] = native(mse[k][scored["errors"][0]])
            arrays[f"{name}_estimate_{k}"] = np.stack([native(r["estimates"][k]) for r in sims]).astype(np.float32)
        # everything an outside script needs to rescore every run
        arrays[f"{name}_truth_all"] = np.stack([native(r["truth"]) for r in sims])
        if first["inputs"] is not None:
            arrays[f"{name}_inputs"] = np.stack([native(r["inputs"]) for r in sims]).astype(np.float32)
        arrays[f"{name}_observations"] = np.stack([native(r["observations"]) for r in sims])
        arrays[f"{name}_obs_ticks"] = native(first["obs_ticks"])
    arrays["time"] = np.arange(f.steps + 1)
    numbers["key_metric"] = float(np.mean([v["mse_time_avg"][f.filters[0]] for v in numbers["setups"].values()]))
    if filter_time:  # this session's seconds: each setup's wall time, each filter's predict and update calls
        numbers["timing"] = {"setup_wall_s": wall, "filter_s_per_setup": filter_time, "compiled": setup.compile}
        numbers["filter_time_s"] = {k: sum(v[k] for v in filter_time.values()) for k in f.filters}
    record = None if replay is not None else _reference_record(setup, done, diagnostics)
    for name, v in numbers["setups"].items():
        log.info("setup %s: root mean square errors %s", name,
                 "; ".join(f"{k.upper()} " + ", ".join(f"{e} {r:.4g}" for e, r in errs.items())
                           for k, errs in v["rmse"].items()))
    return DynamicResult(numbers, arrays, rms_per_tick, record)


def _reference_record(setup: FilterSetup, done: dict, diagnostics: dict) -> dict | None:
    """The reference's draws at every tick of every simulation and setup, with the measurements they
    took and what they cost (None where some simulation has none: no reference that carries particles)."""
    reference = reference_of(setup.settings.filter.filters)
    runs = [r for sims in done.values() for r in sims.values()]
    if reference is None or not runs or not all("reference_draws" in r for r in runs):
        return None
    setups = _setups(setup.settings.filter)
    return {"meta": reference_meta(setup),
            "setups": {name: {"u_assumed": setups[name],
                              "costs": diagnostics.get(name, {}).get(reference, {}).get("costs", {}),
                              "sims": {i: {"draws": r["reference_draws"], "observations": r["observations"]}
                                       for i, r in sims.items()}}
                       for name, sims in done.items()}}


