"""The filter benchmarks under the evaluation protocol (scripts/protocol.py): `make filter-seeds`,
`make localization`, `make scaling-filter`.

    python scripts/filter_benchmark.py s1 [--seeds 1000 1001] [--docs docs/filter-seeds.md] [-- key=value]

For each configuration of the benchmark and each seed, one `otm filter` run with every filter on the
same simulations, then the standard SIR at the OT filter's wall time and at its model simulations
(runs of their own, on the same simulations). The tables pool every simulation of every seed: each
statistic is its value and 95% bootstrap interval. Written to outputs/filter-benchmark/<name>/<time>/
(benchmark.md, benchmark.json) and, with --docs, to a dated page there.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from protocol import (EVALUATION_SEEDS, FILTER_LABELS, TUNING_SEEDS, cell, cost_cell, equal_label,
                      interval, pool, run_equal_compute, run_filter)
from seed_tables import run_jobs, shown_folder, write_docs_page

from otm.filtering.filters import REFERENCES, reference_of


@dataclass
class Benchmark:
    title: str
    intro: str
    model: str
    filters: list[str]
    #: (label, overrides) of each configuration
    configs: list[tuple[str, list[str]]]
    #: the model's errors the tables show, the first the headline (mode-aware)
    errors: list[str]
    calibration: list[str]
    seeds: list[int]
    steps: int
    #: the reference of the configurations (exact, smc_reference)
    reference: str | None = "exact"
    #: per configuration label, filters that replace the benchmark's
    filters_for: dict[str, list[str]] = field(default_factory=dict)
    command: str = ""
    #: (label, overrides, filters, seeds) of runs that check the reference, with no equal-compute rows
    checks: list[tuple[str, list[str], list[str], list[int]]] = field(default_factory=list)
    checks_intro: str = ""
    #: the filter rerun at the OT filter's wall time and simulations: the standard SIR, or for a
    #: likelihood-free model ABC-SMC
    baseline: str = "sir"
    #: per configuration label, the model (default ``model``)
    models_for: dict[str, str] = field(default_factory=dict)
    #: how many of ``errors`` the verdicts compare (the rest are labelled extras)
    headline: int = 1
    #: per configuration label, the configuration whose main run's reference it replays at each seed (the
    #: same simulations: a budget point of one configuration), where that run holds its record
    reference_shared: dict[str, str] = field(default_factory=dict)
    #: per configuration label, the equal-compute reruns it gets (default both: "time", "simulations")
    equal_for: dict[str, tuple[str, ...]] = field(default_factory=dict)


S1 = Benchmark(
    title="The S1 dynamic filter under the evaluation protocol",
    intro=("The paper's dynamic S1 example (uniform prior, range sensor ell = 0.5, noise 0.1, process noise 0.1, "
           "20 steps, 1000 particles, 10 simulations per seed, 4 seeds), shipped recipe (`model=s1_dynamic`: the OT filter "
           "trains each step's map on a localised prior, `filter.localise=0.2`, as the Gaussian OT map in the chart "
           "plus a checked network correction trained at every 5th update, `filter.train_every=5`), in two setups: "
           "the filters told "
           "the true velocity (known) and told u = 0 (unknown). The exact grid filter is the reference."),
    model="s1_dynamic", filters=["ot", "abc", "sir", "sir_reg", "sir_always", "enkf", "exact"],
    configs=[("N = 1000", [])], errors=["angle", "f"], calibration=["hpd50", "hpd90"], seeds=EVALUATION_SEEDS[:4],
    steps=20, command="make filter-seeds")

TORUS = Benchmark(
    title="Filtering on the torus T^d under the evaluation protocol",
    intro=("d copies of the dynamic S1 example on T^d (each angle its own range reading; u = 0.1 known; 20 steps, "
           "10 simulations per seed), shipped recipe (`model=torus_dynamic`). With `model.coupling` > 0 each angle "
           "also turns towards its ring neighbours (Kuramoto), no product filter is exact, and the reference is a "
           "tempered SMC over particle paths whose moves draw each angle's whole path exactly given the others "
           "(`gibbs_reference`; its accuracy: \"The reference\" below). The per-angle SIR runs a SIR on each "
           "angle's own reading: exact without coupling."),
    model="torus_dynamic", filters=["ot", "sir", "sir_reg", "sir_product", "enkf", "exact"],
    configs=[(f"d = {d}", [f"model.dim={d}"]) for d in (8, 16)]
    + [("d = 8, coupling 0.3", ["model.dim=8", "model.coupling=0.3"])],
    errors=["angle", "f"], calibration=["hpd50", "hpd90"], seeds=EVALUATION_SEEDS[:1], steps=20,
    filters_for={"d = 8, coupling 0.3": ["ot", "sir", "sir_reg", "sir_product", "enkf", "gibbs_reference"]},
    command="make scaling-filter",
    checks=[("coupling 0: the reference against the exact filter", ["model.dim=8"], ["gibbs_reference", "exact"],
             [1000]),
            ("coupling 0.3: the reference against twice its chains and sweeps", ["model.dim=8", "model.coupling=0.3"],
             ["gibbs_reference_long", "gibbs_reference"], [1000])],
    checks_intro=("The coupled rows' reference (`filter=gibbs_reference`, its defaults: `filter.reference_chains`, "
                  "`filter.reference_sweeps`, `filter.reference_cells`) is a resample-move SMC over particle paths: "
                  "at every reading the chains are reweighted in tempering stages (each keeping half the weight's "
                  "effective sample size), resampled, and moved by draws of each angle's whole path given the "
                  "others' (forward filtering, backward sampling on a grid), and by Metropolis moves that mirror "
                  "blocks of neighbouring angles. At coupling 0 the product grid filter is exact: the first check "
                  "runs the reference beside it (its ED / floor is to the exact posterior; 1 is as close as a second "
                  "exact sample). With coupling no exact filter exists at d = 8: the second check runs it beside "
                  "the same sampler with twice the chains and twice the sweeps (`gibbs_reference_long`), its ED / "
                  "floor to that larger run. (At d = 2 with coupling 0.3, tests/test_gibbs_reference.py checks it "
                  "against an exact joint grid filter.) A check passes with the error within the other's interval "
                  "and ED / floor at most 2 (its upper 95% bound); below each table, the ED / floor at each scored "
                  "tick."))

LOCALIZATION = Benchmark(
    title="SE(2) localization under the evaluation protocol",
    intro=("UKF-M's SE(2) benchmark (Barrau & Bonnabel 2017, Sec. IV): odometry at 100 Hz around a 5 m circle in "
           "40 s, GPS at 1 Hz with std 1 m, initial heading error N(0, 45 deg^2); 30 runs per seed, shipped recipe "
           "(`model=se2_localization`: the OT filter's Gaussian OT map in SE(2)'s group chart plus a checked network "
           "correction, trained at every 5th GPS update). The EnKF updates in the same group chart. No exact filter exists: errors are against the "
           "truth; NEES / 3 is 1 for a consistent filter."),
    model="se2_localization", filters=["ot", "gaussian", "sir", "sir_reg", "enkf", "iekf"],
    configs=[("N = 100", ["filter.particles=100", "filter.simulations=30"]), ("N = 1000", ["filter.simulations=30"])],
    errors=["heading", "position"],
    calibration=["nees"], seeds=EVALUATION_SEEDS[:1], steps=4000, reference=None, headline=2,
    command="make localization")

LANDMARKS = Benchmark(
    title="Likelihood-free SE(2) localization under the evaluation protocol",
    intro=("UKF-M's robot (odometry at 100 Hz around a 5 m circle in 40 s, initial heading error N(0, 45 deg^2)) "
           "read once a second by a ray-cast sensor that reports two landmarks in the robot's frame, saturated at "
           "6 m along their bearing, with N(0, 0.2^2) noise and a 10% chance of a spurious return "
           "(`model=se2_landmarks`). The model only simulates its readings: SIR has no likelihood to weigh by, so "
           "the baselines are the filters that need only the simulator: the EnKF on simulated readings (in SE(2)'s "
           "group chart, as the OT filter's Gaussian part) and ABC-SMC with an adaptive tolerance, the latter rerun "
           "at the OT filter's wall time and at its model simulations (an ABC-SMC move re-propagates a particle "
           "through the 100 odometry ticks since the last reading: each counts). 20 runs per seed. The OT filter's "
           "recipe is `se2_localization`'s before that one was amortised (it trains at every update), with a "
           "robust gate on its Gaussian part (`filter.gate=1.5`: each reading component's innovation clipped at 1.5 "
           "robust std, the gain fitted on the simulated pairs inside the gate), picked with the Gaussian map "
           "alone on tuning seeds 0-9 (docs/tuning-se2-landmarks.md). The EnKF runs plain and behind the same gate "
           "(`enkf_gated`, the robust EnKF one would run against outliers: the measurement clipped, each member "
           "whose simulated reading falls outside the gate given a clean one, so its gain is the clean "
           "members'), at the OT recipe's gate, not tuned for it. On tuning seed 0 (4 "
           "runs, before the gate) the recipe was checked against two variants: without "
           "its Gaussian part (9.5 deg, 1.04 m against 8.6 deg, 0.37 m) and with a localised prior "
           "(`filter.localise=0.2`: about 85 s an update, not finished). The OT filter's check drops a network "
           "correction unless it beats its Gaussian map alone on held-out states, calibration included, by one "
           "standard error (`filter.check_calibration`, `filter.check_margin`: docs/tuning-check-calibration.md, "
           "docs/tuning-check-margin.md). The margin was added after this page's first run, where at N = 250 on "
           "seed 1000 the corrections kept without it lost one run's track; it was chosen on the tuning seeds, "
           "and seed 1001 was first run with it. N = 250 runs the same recipe at a quarter of the particles, and "
           "so a quarter of the simulations (tuning seed 0, 20 runs: the Gaussian map alone scored 0.226 m there "
           "against 0.223 m at N = 1000; ABC-SMC at about the OT filter's simulations, 0.708 m at N = 54 and "
           "0.573 m at N = 213). No exact filter exists: errors are against the truth; NEES / 3 is 1 for a "
           "consistent filter."),
    model="se2_landmarks", filters=["ot", "gaussian", "enkf", "enkf_gated", "abc_smc"],
    configs=[("N = 1000", []), ("N = 250", ["filter.particles=250"])], errors=["heading", "position"],
    calibration=["nees"], seeds=EVALUATION_SEEDS,
    steps=4000, reference=None, baseline="abc_smc", headline=2, command="make likelihood-free")

TORUS_LF_MAIN, TORUS_LF_TENTH = "d = 8, coupling 0.3", "d = 8, coupling 0.3, a tenth of the training pairs"
TORUS_LF = Benchmark(
    title="The coupled torus filtered from its simulator alone",
    intro=("`model=torus_dynamic model.dim=8 model.coupling=0.3` (Kuramoto-coupled angles, a range reading each; "
           "20 steps, 10 simulations per seed, ten evaluation seeds) run by the filters that need only a reading "
           "simulator: the OT filter (the torus recipe), the EnKF on simulated readings, and ABC-SMC with an "
           "adaptive tolerance, the latter "
           "rerun at the OT filter's wall time and at its model simulations. The likelihood is used only by the "
           "reference (`gibbs_reference`, whose own check is in docs/scaling-filter.md: ED / floor 12 [4.6, 24] to a "
           "run with twice its chains and sweeps, so only ED / floor differences well above that are resolved). "
           "The second configuration is a budget point of the first: the OT filter trained on a tenth of its "
           "recipe's pairs (`filter.obs_per_particle=3`, fixed before any evaluation run; on tuning seeds 0 and 1, "
           "two simulations each, its angle RMSE was 0.70 and 0.41 against 0.45 and 0.44 with the recipe's 30), so "
           "at about a ninth of its simulations. Its training iterations, which set its time, are the recipe's, "
           "so ABC-SMC at its wall time is the first configuration's row and only ABC-SMC at its simulations is "
           "rerun; it replays the first configuration's reference where that run recorded it "
           "(`filter.reference_from`)."),
    model="torus_dynamic", filters=["ot", "enkf", "abc_smc", "gibbs_reference"],
    configs=[(TORUS_LF_MAIN, ["model.dim=8", "model.coupling=0.3"]),
             (TORUS_LF_TENTH, ["model.dim=8", "model.coupling=0.3", "filter.obs_per_particle=3"])],
    errors=["angle", "f"], calibration=["hpd50", "hpd90"], seeds=EVALUATION_SEEDS, steps=20,
    reference="gibbs_reference", baseline="abc_smc", command="make likelihood-free",
    reference_shared={TORUS_LF_TENTH: TORUS_LF_MAIN}, equal_for={TORUS_LF_TENTH: ("simulations",)})

MARKER = Benchmark(
    title="SO(3) attitude from a symmetric marker, likelihood-free",
    intro=("`model=so3_marker`: a gyro at 10 Hz (noise 0.05 rad/s) and, every 5 ticks, a camera that reports a "
           "planar marker's axes in the body frame up to a random sign (the marker looks the same after a half "
           "turn about its normal), with N(0, 0.1^2) noise and a 10% chance of missing it; Haar prior; 50 ticks, "
           "10 simulations per seed. The posterior keeps two modes of equal mass, so the errors are read off "
           "each filter's particles: `orbit`, the RMS angle (deg) to the nearer of the truth's two images, and "
           "`balance`, the RMS gap between the mass on the truth's own mode and one half (0 for the true "
           "posterior, 0.5 for a filter that keeps one mode; the Haar prior itself scores 108 deg and 0, so "
           "neither is a bar alone). The OT filter's recipe (`conf/recipe/so3_marker.yaml`) was set on tuning seed "
           "0: 1000 training iterations a step (orbit 41 deg) against 300 (84 deg). Only the simulator is given: the baselines are the "
           "EnKF on simulated readings and ABC-SMC, the latter rerun at the OT filter's wall time and simulations. "
           "No reference posterior: no ED column."),
    model="so3_marker", filters=["ot", "enkf", "abc_smc"], configs=[("N = 1000", [])], errors=["orbit", "balance"],
    calibration=[], seeds=EVALUATION_SEEDS[:1], steps=50, reference=None, baseline="abc_smc", headline=2,
    command="make likelihood-free")

BENCHMARKS = {"s1": S1, "torus": TORUS, "localization": LOCALIZATION, "landmarks": LANDMARKS, "torus_lf": TORUS_LF,
              "marker": MARKER}


def run_tag(label: str, seed: int) -> str:
    """The run folder of one configuration at one seed."""
    return re.sub(r"[^A-Za-z0-9._]+", "", label.replace(",", "_")) + f"_seed{seed}"


def _add_missing_filters(main: dict, filters: list[str], base: list[str], run_dir: Path, reference: str | None):
    """Filters of the benchmark that a reused main run lacks (added to the benchmark after it ran): run on the
    same simulations in a run of their own (``<run>_more``, replaying the main run's reference where it
    recorded one), their rows merged into ``main``."""
    setups = main["setups"]
    missing = [f for f in filters if f not in next(iter(setups.values()))["summary"]]
    if not missing:
        return
    replay = [f"filter.reference_from={run_dir.resolve()}"] if (run_dir / "reference.pt").is_file() else []
    extra = [reference] if reference and replay and reference not in missing else []
    more = run_filter([*base, *replay, f"filter.filters=[{','.join(missing + extra)}]"],
                      run_dir.with_name(run_dir.name + "_more"))
    if "error" in more:
        return
    for setup, rows in setups.items():
        for part in ("summary", "compute"):
            rows[part].update({f: v for f, v in more["setups"][setup][part].items() if f in missing})
    main.setdefault("added_filters", []).extend(missing)


def run_seed(bench: Benchmark, label: str, overrides: list[str], seed: int, extra: list[str], root: Path,
             filters: list[str] | None = None, equal: bool = True) -> dict:
    """One configuration at one seed: the main run and, per setup (with ``equal``), the SIR at equal wall
    time and simulations."""
    filters = filters or bench.filters_for.get(label, bench.filters)
    reference = reference_of(filters)
    tag = run_tag(label, seed)
    base = [f"model={bench.models_for.get(label, bench.model)}", f"seed={seed}", *overrides, *extra]
    t0 = time.perf_counter()
    shared = root / run_tag(bench.reference_shared[label], seed) if label in bench.reference_shared else None
    replay = [f"filter.reference_from={shared.resolve()}"] if shared and (shared / "reference.pt").is_file() else []
    main = run_filter([*base, *replay, f"filter.filters=[{','.join(filters)}]"], root / tag)
    if "error" not in main:
        _add_missing_filters(main, filters, base, root / tag, reference)
    out = {"label": label, "seed": seed, "main": main, "equal": {}}
    if "error" in main or not equal:
        return out
    for setup in main["setups"]:
        one_setup = [f"~filter.u_assumed.{other}" for other in main["setups"] if other != setup]
        out["equal"][setup] = run_equal_compute([*base, *one_setup], main, setup, bench.steps, root, f"{tag}_{setup}",
                                                extra_filters=(reference,) if reference else (),
                                                baseline=bench.baseline, reference_from=root / tag,
                                                kinds=bench.equal_for.get(label, ("time", "simulations")))
    print(f"  {label}, seed {seed}: {time.perf_counter() - t0:.0f} s", flush=True)
    return out


def table(bench: Benchmark, results: list[dict], label: str, setup: str, equal: bool = True) -> tuple[list[str], dict]:
    """The markdown rows of one configuration and setup, and their numbers."""
    mains = [r["main"] for r in results if r["label"] == label and "error" not in r["main"]]
    if not mains:
        return [f"(every run of {label} failed)"], {}
    filters = list(mains[0]["setups"][setup]["summary"])
    head = ["filter", *[f"{e} RMSE" for e in bench.errors]]
    if reference_of(filters) is not None:
        head.append("ED / floor")
    head += [*bench.calibration, "s / run", "simulations / run"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    numbers = {}

    def row(name: str, runs: list[dict], key: str, title: str):
        stats = {e: interval(pool(runs, setup, key, f"{e}_rmse"), rms=True) for e in bench.errors}
        stats["ed_over_floor"] = interval(pool(runs, setup, key, "ed_over_floor"))
        for c in bench.calibration:
            stats[c] = interval(pool(runs, setup, key, c))
        wall, sims = cost_cell(runs, setup, key)
        cells = [title, *[cell(stats[e]) for e in bench.errors]]
        if "ED / floor" in head:
            cells.append(cell(stats["ed_over_floor"], 2))
        cells += [cell(stats[c], 2) for c in bench.calibration] + [wall, sims]
        lines.append("| " + " | ".join(cells) + " |")
        numbers[name] = {k: list(v) for k, v in stats.items()} | {"wall_s_per_run": wall, "simulations_per_run": sims}

    for name in filters:
        row(name, mains, name, FILTER_LABELS.get(name, name))
    for kind in bench.equal_for.get(label, ("time", "simulations")) if equal else ():
        key = f"{bench.baseline}_equal_{kind}"
        eq = [r["equal"][setup][kind] for r in results if r["label"] == label and setup in r.get("equal", {})]
        runs = [e["metrics"] for e in eq if "error" not in e["metrics"]]
        if not runs:
            lines.append(f"| {equal_label(key)} | failed |")
            continue
        ns = sorted(e["particles"] for e in eq)
        halved = any(e["halved"] for e in eq)
        note = f"N = {ns[len(ns) // 2]:,}" + (" (memory-capped)" if halved else "")
        if kind == "time" and not all(e["wall_ok"] for e in eq):
            note += ", short of OT's time on some seeds"
        ratios = sorted(e["wall_ratio"] for e in eq if "wall_ratio" in e)
        if kind == "time" and ratios:
            note += f", {ratios[len(ratios) // 2]:.2g}x OT's time"
        row(key, runs, bench.baseline, f"{equal_label(key)}, {note}")
    return lines, numbers


def _name(key: str) -> str:
    return FILTER_LABELS.get(key) or equal_label(key) or key.replace("_", " ")


def _compare(a: str, x: tuple, b: str, y: tuple, metric: str) -> str:
    """'a is ahead of b on metric (x against y)', or 'within each other's intervals'."""
    nums = f"{x[0]:.3g} [{x[1]:.3g}, {x[2]:.3g}] against {y[0]:.3g} [{y[1]:.3g}, {y[2]:.3g}]"
    if x[2] < y[1]:
        return f"{a} is ahead of {b} on {metric} ({nums})"
    if y[2] < x[1]:
        return f"{b} is ahead of {a} on {metric} ({y[0]:.3g} [{y[1]:.3g}, {y[2]:.3g}] against {x[0]:.3g} " \
               f"[{x[1]:.3g}, {x[2]:.3g}])"
    return f"{a} and {b} are within each other's intervals on {metric} ({nums})"


def verdict(bench: Benchmark, numbers: dict) -> str:
    """Who wins, from the rows: OT against the best other filter on each headline error (and on ED / floor
    where there is a reference), against the baseline at its wall time and simulations, and against its
    own ablations."""
    if "ot" not in numbers:
        return ""
    heads = bench.errors[:bench.headline]
    metrics = [(e, f"{e} RMSE") for e in heads] + ([("ed_over_floor", "ED / floor")] if bench.reference else [])
    parts = []
    for key, label in metrics:
        ot = numbers["ot"][key]
        others = {k: v[key] for k, v in numbers.items()
                  if k != "ot" and k not in REFERENCES and math.isfinite(v[key][0])}
        if not math.isfinite(ot[0]) or not others:
            continue
        best = min(others, key=lambda k: others[k][0])
        parts.append(_compare("OT", ot, _name(best), others[best], label))
    for e in heads:
        ot = numbers["ot"][e]
        for k in (f"{bench.baseline}_equal_time", f"{bench.baseline}_equal_simulations", "abc", "gaussian"):
            if k in numbers and math.isfinite(numbers[k][e][0]):
                parts.append(_compare("OT", ot, _name(k), numbers[k][e], f"{e} RMSE"))
    return "; ".join(dict.fromkeys(parts)) + "." if parts else ""


def per_tick(mains: list[dict], setup: str) -> str:
    """The checked reference's ED / floor at every scored tick: the simulations' mean energy distance over
    their mean floor (the table's ED / floor is each simulation's mean over these ticks)."""
    ticks: dict[str, list[float]] = {}
    for m in mains:
        for name, by_tick in m["setups"][setup]["ed_over_floor"].items():
            for t, v in by_tick.items():
                if v is not None:
                    ticks.setdefault(t, []).append(v)
    if not ticks:
        return ""
    cells = ", ".join(f"{t}: {sum(v) / len(v):.3g}" for t, v in sorted(ticks.items(), key=lambda kv: int(kv[0])))
    return f"ED / floor at each scored tick (mean distance over mean floor, tick: value): {cells}."


def reference_verdict(bench: Benchmark, numbers: dict) -> str:
    """Whether a reference passes a check beside a better one (the exact filter, or its own larger run):
    the same error within the intervals and an energy distance to the better one within 2x the floor."""
    against = reference_of(list(numbers))
    checked = next((k for k in numbers if k in REFERENCES and k != against), None)
    e = bench.errors[0]
    if against is None or checked is None:
        return ""
    r, x, ed = numbers[checked][e], numbers[against][e], numbers[checked]["ed_over_floor"]
    whose = "the exact filter's" if against == "exact" else "the larger run's"
    agrees = r[1] <= x[2] and x[1] <= r[2]
    close = math.isfinite(ed[0]) and ed[2] <= 2.0
    nums = (f"{e} RMSE {r[0]:.3g} [{r[1]:.3g}, {r[2]:.3g}] against {whose} {x[0]:.3g} [{x[1]:.3g}, {x[2]:.3g}], "
            f"ED / floor {ed[0]:.3g} [{ed[1]:.3g}, {ed[2]:.3g}] to it")
    if agrees and close:
        return f"The reference passes: {nums}."
    return (f"**The reference fails this check** (ED / floor at most 2): {nums}. "
            + ("Its error against the truth agrees, but its draws are further from the other's than a second "
               "sample would be: the rows' ED / floor (to it) carry an error of that size, so only differences "
               "well above it are resolved; their errors against the truth stand." if agrees else
               "At this size it is not an accurate posterior, so the rows' ED / floor (to it) and its own row "
               "are not a bar; their errors against the truth stand."))


def plot(bench: Benchmark, panels: list[tuple[str, dict]], seeds: list[int], path: Path) -> None:
    """One panel per configuration and setup: each row's headline error (and ED / floor where there is a
    reference) with its 95% interval, the OT filter's row in its own colour."""
    from otm.plots.style import figure, save

    metrics = [bench.errors[0] + " RMSE"] + (["ED / floor"] if bench.reference else [])
    fig = figure(bench.title, f"{bench.errors[0]} error{' and energy distance' if bench.reference else ''}, "
                 f"95% intervals, seeds "
                 f"{', '.join(map(str, seeds))}", (4.6 * len(metrics), 0.4 + 2.6 * len(panels)))
    axes = fig.subplots(len(panels), len(metrics), squeeze=False)
    for (title, numbers), row in zip(panels, axes):
        names = [k for k in numbers if k not in REFERENCES]
        for ax, metric in zip(row, metrics):
            key = bench.errors[0] if metric.endswith("RMSE") else "ed_over_floor"
            ys = range(len(names))
            for y, k in zip(ys, names):
                v, lo, hi = numbers[k][key]
                if math.isfinite(v):
                    ax.errorbar([v], [y], xerr=[[v - lo], [hi - v]], fmt="o", capsize=3,
                                color="C3" if k == "ot" else "C0")
            ax.set_yticks(list(ys), [_name(k) for k in names], fontsize=7)
            ax.invert_yaxis()
            ax.set_xlabel(metric)
            if key == "ed_over_floor":
                ax.set_xscale("log")
                ax.axvline(1.0, color="0.5", lw=0.8, ls="--")
            ax.set_title(title, fontsize=9)
    save(fig, path.parent, path.name)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("benchmark", choices=sorted(BENCHMARKS))
    ap.add_argument("--seeds", type=int, nargs="+", default=None, help="default: the benchmark's evaluation seeds")
    ap.add_argument("--configs", nargs="+", default=None, help="configuration labels to run (default all)")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--docs", type=Path, default=None)
    argv = sys.argv[1:]
    extra = argv[argv.index("--") + 1:] if "--" in argv else []
    a = ap.parse_args(argv[:argv.index("--")] if "--" in argv else argv)
    a.overrides = extra
    bench = BENCHMARKS[a.benchmark]
    seeds = a.seeds or bench.seeds
    tuned = sorted(set(seeds) & set(TUNING_SEEDS))
    if tuned:
        print(f"note: seeds {tuned} are tuning seeds; the docs report evaluation seeds {bench.seeds}")
    root = a.out or Path("outputs/filter-benchmark") / a.benchmark / time.strftime("%Y-%m-%d_%H-%M-%S")
    root.mkdir(parents=True, exist_ok=True)
    t0, started = time.perf_counter(), time.time()
    configs = [c for c in bench.configs if a.configs is None or c[0] in a.configs]
    checks = {c[0]: c for c in bench.checks if a.configs is None or c[0] in a.configs}
    jobs = [(label, seed) for label, _ in configs for seed in seeds]
    jobs += [(label, seed) for label, (_, _, _, check_seeds) in checks.items() for seed in check_seeds]
    overrides = dict(configs) | {label: c[1] for label, c in checks.items()}

    def one(label, seed):
        if label in checks:
            return run_seed(bench, label, overrides[label], seed, a.overrides, root, filters=checks[label][2],
                            equal=False)
        return run_seed(bench, label, overrides[label], seed, a.overrides, root)

    results = run_jobs(one, jobs, a.jobs)
    sections, panels, verdicts, payload = [], [], [], {"benchmark": a.benchmark, "seeds": seeds, "configs": {}}
    for label, _ in configs:
        mains = [r["main"] for r in results if r["label"] == label and "error" not in r["main"]]
        setups = list(mains[0]["setups"]) if mains else []
        for setup in setups:
            lines, numbers = table(bench, results, label, setup)
            head = f"### {label}" + (f", {setup}" if len(setups) > 1 else "")
            said = verdict(bench, numbers)
            sections += [head, "", said, "", *lines, ""]
            verdicts.append(f"- {head.removeprefix('### ')}: {said}")
            payload["configs"][f"{label}/{setup}"] = numbers
            panels.append((head.removeprefix("### "), numbers))
    cmd = f"python scripts/filter_benchmark.py {a.benchmark} --seeds {' '.join(map(str, seeds))}"
    if checks:
        sections += ["## The reference", "", bench.checks_intro, ""]
        for label in checks:
            mains = [r["main"] for r in results if r["label"] == label and "error" not in r["main"]]
            for setup in (list(mains[0]["setups"]) if mains else []):
                lines, numbers = table(bench, results, label, setup, equal=False)
                said = reference_verdict(bench, numbers)
                sections += [f"### {label}", "", said, "", *lines, "", per_tick(mains, setup), ""]
                if said.startswith("**The reference fails"):
                    ed = numbers[next(k for k in numbers if k in REFERENCES and k != reference_of(list(numbers)))][
                        "ed_over_floor"]
                    verdicts.append(f"- The reference fails its check ({label}, below: ED / floor {ed[0]:.3g} "
                                    f"[{ed[1]:.3g}, {ed[2]:.3g}] where 2 is the bar): the ED / floor of the rows it "
                                    f"scores carries an error of that size; their errors against the truth stand.")
                payload["configs"][f"{label}/{setup}"] = numbers
    summary = ["## Where the OT filter is the right choice, and where it is not", "",
               "From the rows below (value [95% interval]; \"ahead\" only where the intervals do not overlap):", "",
               *verdicts, ""]
    added = list(dict.fromkeys(f for r in results for f in r["main"].get("added_filters", [])))
    runs = [d / "metrics.json" for d in root.iterdir() if (d / "metrics.json").is_file()]
    reused = sum(f.stat().st_mtime < started for f in runs)
    md = "\n".join(summary + ["## The tables", ""] + sections) + (f"\nEvery cell: the value [95% bootstrap interval] over the simulations of seeds "
                                f"{seeds} (evaluation seeds: no recipe was tuned on them). `{cmd}`; runs in "
                                f"{shown_folder(root)}, figure benchmark.png there"
                                + (f"; {reused} of its {len(runs)} runs were finished by earlier invocations "
                                   f"and reused" if reused else "") + "."
                                + (f" The rows of {', '.join(_name(f) for f in added)} come from runs of their "
                                   f"own on the same simulations (the `_more` folders): the filter joined the "
                                   f"benchmark after its main runs." if added else "") + "\n")
    (root / "benchmark.md").write_text(md)
    if panels:
        plot(bench, panels, seeds, root / "benchmark.png")
    (root / "benchmark.json").write_text(json.dumps({**payload, "runs": results}, indent=1, default=str))
    print(md)
    if a.docs:
        if panels:
            figure_path = a.docs.with_suffix(".png")
            shutil.copyfile(root / "benchmark.png", figure_path)
            md = f"![{bench.title}]({figure_path.name})\n\n{md}"
        write_docs_page(a.docs, bench.title, bench.intro, md, bench.command or cmd, time.perf_counter() - t0)


if __name__ == "__main__":
    main()
