"""The evaluation protocol every filter benchmark applies (docs/guide.md, "The evaluation protocol").

- Seeds: recipes are tuned on TUNING_SEEDS; the tables report EVALUATION_SEEDS, which no recipe saw.
- Rows: every filter of the run, and for the OT filter's run the standard SIR at equal wall time (N
  chosen so that its wall time is at least the OT filter's, and at most TIME_OVERSHOOT times it) and at
  equal simulations (N x ticks = the OT filter's propagations and readings), each run on the same
  simulations.
- Statistics: every number with its 95% bootstrap interval over all simulations of all seeds (the
  per-run values pooled, resampled together).

The benchmark scripts call :func:`run_filter` for each configuration and :func:`pooled_rows` to
tabulate; a run that fails records its error, and a size that does not fit in memory is halved
until it runs, the table saying so.
"""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np

#: seeds the shipped recipes were (or may be) tuned on
TUNING_SEEDS = list(range(0, 10))
#: seeds the docs report; no recipe was tuned on them
EVALUATION_SEEDS = list(range(1000, 1010))

#: how each filter's row is labelled
FILTER_LABELS = {"ot": "OT", "abc": "ABC (OT's localised prior, no map)", "gaussian": "OT's Gaussian map (no network)",
                 "sir": "SIR (ESS < N/2)", "sir_reg": "regularised SIR", "sir_always": "SIR (resample every update)",
                 "sir_product": "per-angle SIR", "enkf": "EnKF (in the chart)",
                 "enkf_gated": "EnKF behind OT's reading gate", "iekf": "invariant EKF",
                 "exact": "exact (grid)", "smc_reference": "reference (tempered SMC)",
                 "gibbs_reference": "reference (path Gibbs)",
                 "gibbs_reference_long": "reference, twice the chains and sweeps", "abc_smc": "ABC-SMC"}
#: an equal-time run whose wall time is within [0.95, TIME_OVERSHOOT] x the OT filter's is at its time;
#: past it, the run is repeated with fewer particles
TIME_OVERSHOOT = 1.5
#: the short name of a baseline rerun at the OT filter's cost ("SIR at OT's wall time")
BASELINE_NAMES = {"sir": "SIR", "abc_smc": "ABC-SMC"}


def equal_label(key: str) -> str | None:
    """'SIR at OT's wall time' for the row key 'sir_equal_time' (None for any other key)."""
    m = re.fullmatch(r"(\w+?)_equal_(time|simulations)", key)
    if not m:
        return None
    return f"{BASELINE_NAMES.get(m[1], m[1])} at OT's {'wall time' if m[2] == 'time' else 'simulations'}"


def run_filter(args: list[str], run_dir: Path, log=print) -> dict:
    """`otm filter args` into run_dir (kept when finished: a rerun reuses it); its metrics, or
    {"error": ...} naming the exit and the last line."""
    metrics = run_dir / "metrics.json"
    if metrics.is_file() and json.loads(metrics.read_text()).get("status") == "finished":
        return json.loads(metrics.read_text())
    cmd = [sys.executable, "-m", "otm", "filter", *args, "threads=1", "figures=false", f"hydra.run.dir={run_dir}"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        last = (proc.stderr.strip().splitlines() or ["?"])[-1]
        log(f"  failed ({proc.returncode}): {' '.join(args)}: {last}")
        return {"error": proc.returncode, "message": last}
    return json.loads(metrics.read_text())


def ot_costs(metrics: dict, setup: str, name: str = "ot") -> tuple[float, float]:
    """(wall seconds per run, model simulations per run) of the filter ``name`` in ``setup``."""
    c = metrics["setups"][setup]["compute"][name]
    return c["wall_s_per_run"], c["propagations"] + c["readings"]


def equal_compute_particles(metrics: dict, setup: str, steps: int, probe: str = "sir") -> dict[str, int]:
    """The particle counts of the baseline ``probe`` that match the OT filter's cost: ``time`` (its wall
    time, from the baseline of the same run scaled linearly in N, with a margin), ``simulations`` (OT's
    model calls over the baseline's per particle in the same run: ticks for SIR)."""
    wall, sims = ot_costs(metrics, setup)
    c = metrics["setups"][setup]["compute"][probe]
    n = metrics["particles"]
    per_particle = max(c["wall_s_per_run"], 1e-9) / n
    per_sims = (c["propagations"] + c["readings"]) / n
    return {"time": int(math.ceil(1.1 * wall / per_particle)), "simulations": int(math.ceil(sims / per_sims))}


def _finished(root: Path, prefix: str) -> int | None:
    """The N of the run ``<prefix><N>`` under root that an earlier invocation accepted (its protocol.json;
    else the largest finished N): a rerun keeps what it measured."""
    def finished(d: Path) -> bool:
        m = d / "metrics.json"
        return m.is_file() and json.loads(m.read_text()).get("status") == "finished"

    runs = {int(d.name[len(prefix):]): d for d in root.glob(f"{prefix}*") if d.name[len(prefix):].isdigit()
            and finished(d)}
    accepted = [n for n, d in runs.items() if (d / "protocol.json").is_file()]
    return max(accepted or runs) if runs else None


def _out_of_memory(res: dict) -> bool:
    """Whether a failed run was refused for memory, or killed by the kernel's OOM killer (another job
    took the memory): a smaller N may run."""
    return "memory" in res.get("message", "") or res["error"] in (-9, 137)


def _probe_equal_time(base: list[str], n: int, ot_wall: float, steps: int, root: Path, tag: str, log,
                      max_tries: int = 6, baseline: str = "sir") -> tuple[int, int]:
    """The baseline's N for OT's wall time, from a short probe at ``n`` (a tenth of the ticks, no
    evaluation): at millions of particles a tick costs more per particle than the linear estimate from
    N = 1000 says. A probe refused or killed for memory halves n. Returns (N, how many times it halved)."""
    ticks = max(2, steps // 10)
    for halved in range(max_tries):
        res = run_filter([*base, f"filter.particles={n}", f"filter.filters=[{baseline}]", f"filter.steps={ticks}",
                          "filter.ed_ticks=[]"], root / f"{tag}_{baseline}_probe_{n}", log)
        if "error" not in res:
            setup = next(iter(res["setups"]))
            wall = res["setups"][setup]["compute"][baseline]["wall_s_per_run"] * steps / ticks
            return max(1, int(math.ceil(1.15 * n * ot_wall / max(wall, 1e-9)))), halved
        if not _out_of_memory(res):
            return n, halved
        n //= 2
    return n, max_tries


def run_equal_compute(base: list[str], metrics: dict, setup: str, steps: int, root: Path, tag: str,
                      extra_filters: tuple[str, ...] = (), log=print, max_tries: int = 6,
                      baseline: str = "sir", reference_from: Path | None = None,
                      kinds: tuple[str, ...] = ("time", "simulations")) -> dict[str, dict]:
    """The ``baseline`` (the standard SIR, or ABC-SMC for a likelihood-free model) at equal wall time and
    at equal simulations (each its own run of ``base`` with only that filter, and ``extra_filters`` such
    as the reference): kind -> {"particles", "metrics",
    "halved" (how many times memory halved it or its probe), "wall_ok" (its wall time >= OT's),
    "wall_ratio" (its wall time over OT's)}. The equal-time N moves from the probe's estimate until the
    baseline's wall time lies in [0.95, TIME_OVERSHOOT] x the OT filter's (else the cheapest run at least
    OT's time). The accepted run and its halvings are kept beside it (protocol.json), so a rerun that
    reuses it reports them.
    ``reference_from``: the main run's folder; where it holds its reference's record (reference.pt), the
    reruns replay it (``filter.reference_from``) instead of running the reference again on the same
    simulations. ``kinds``: which of the two to run."""
    want = {k: n for k, n in equal_compute_particles(metrics, setup, steps, baseline).items() if k in kinds}
    ot_wall, _ = ot_costs(metrics, setup)
    done = _finished(root, f"{tag}_{baseline}_time_") if "time" in want else None
    probe_halved = 0
    if done:
        want["time"] = done
    elif "time" in want:
        want["time"], probe_halved = _probe_equal_time(base, want["time"], ot_wall, steps, root, tag, log,
                                                       baseline=baseline)
    filters = f"filter.filters=[{','.join((baseline, *extra_filters))}]"
    if extra_filters and reference_from is not None and (reference_from / "reference.pt").is_file():
        base = [*base, f"filter.reference_from={reference_from.resolve()}"]
    out = {}
    for kind, n in want.items():
        halved, res, wall = probe_halved if kind == "time" else 0, None, float("nan")
        over = None   # (n, res, wall, run_dir) of the cheapest run so far past TIME_OVERSHOOT x OT's time
        for _ in range(max_tries):
            run_dir = root / f"{tag}_{baseline}_{kind}_{n}"
            kept = run_dir / "protocol.json"
            if kept.is_file():
                halved = max(halved, json.loads(kept.read_text())["halved"])
            res = run_filter([*base, f"filter.particles={n}", filters], run_dir, log)
            if "error" in res:
                if not _out_of_memory(res):
                    break
                n //= 2
                halved += 1
                continue
            wall = res["setups"][setup]["compute"][baseline]["wall_s_per_run"]
            # within 5% of OT's time is its time (the timings' own scatter); a rerun keeps what it measured
            if kind != "time" or halved or done or 0.95 * ot_wall <= wall <= TIME_OVERSHOOT * ot_wall:
                break
            if wall > TIME_OVERSHOOT * ot_wall and (over is None or wall < over[2]):
                over = (n, res, wall, run_dir)
            # short of OT's time: more particles; far past it (a tick's cost grows with N or with t faster
            # than the probe saw): fewer, aiming a little above OT's time
            n = int(math.ceil(n * (1.3 if wall < ot_wall else 1.1) * ot_wall / max(wall, 1e-9)))
            if over is not None and n >= over[0]:
                break
        if kind == "time" and over is not None and not 0.95 * ot_wall <= wall <= TIME_OVERSHOOT * ot_wall:
            n, res, wall, run_dir = over   # none landed in the window: the cheapest run at least OT's time
        if res is not None and "error" not in res:
            (run_dir / "protocol.json").write_text(json.dumps({"halved": halved}))
        out[kind] = {"particles": n, "metrics": res, "halved": halved, "wall_ok": bool(wall >= 0.95 * ot_wall),
                     "wall_ratio": wall / ot_wall if ot_wall > 0 else math.nan}
        log(f"  {tag}: {BASELINE_NAMES.get(baseline, baseline)} at equal {kind}: N = {n}{f' (halved {halved}x for memory)' if halved else ''}, "
            f"{wall:.2f} s a run against OT's {ot_wall:.2f} s")
    return out


def pool(runs: list[dict], setup: str, name: str, stat: str) -> np.ndarray:
    """The per-run values of ``stat`` for filter ``name`` in ``setup``, every simulation of every run."""
    vals = []
    for m in runs:
        if "error" in m:
            continue
        row = m["setups"][setup]["summary"].get(name, {})
        if stat in row:
            vals.extend(row[stat]["per_run"])
    return np.asarray(vals, dtype=float)


def interval(values: np.ndarray, rms: bool = False, reps: int = 4000, seed: int = 0) -> tuple[float, float, float]:
    """(statistic, low, high): the mean of ``values`` (or, with ``rms``, the root of the mean of squares'
    mean) and its 95% percentile bootstrap interval over the values."""
    v = values[np.isfinite(values)]
    if v.size == 0:
        return math.nan, math.nan, math.nan
    rng = np.random.default_rng(seed)
    means = v[rng.integers(0, v.size, (reps, v.size))].mean(1)
    lo, hi = np.quantile(means, [0.025, 0.975])
    if rms:
        return math.sqrt(v.mean()), math.sqrt(max(lo, 0.0)), math.sqrt(max(hi, 0.0))
    return float(v.mean()), float(lo), float(hi)


def cell(stat: tuple[float, float, float], digits: int = 3) -> str:
    """'value [low, high]', or '–'."""
    v, lo, hi = stat
    if not math.isfinite(v):
        return "–"
    return f"{v:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


def cost_cell(runs: list[dict], setup: str, name: str) -> tuple[str, str]:
    """(seconds a run, model simulations a run) of a filter, averaged over the runs, as text."""
    walls, sims = [], []
    for m in runs:
        if "error" in m or name not in m["setups"][setup].get("compute", {}):
            continue
        c = m["setups"][setup]["compute"][name]
        walls.append(c["wall_s_per_run"])
        sims.append(c["propagations"] + c["readings"])
    if not walls:
        return "–", "–"
    return f"{np.mean(walls):.3g}", f"{np.mean(sims):.3g}"
