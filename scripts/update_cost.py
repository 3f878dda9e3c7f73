"""The OT filter's cost per update, before and after the amortised recipes (`make update-cost`).

    python scripts/update_cost.py [--cases s1 localization] [--docs docs/update-cost.md] [-- key=value]

For each benchmark, on its evaluation seeds: one `otm filter` run of the shipped recipe (its OT filter
beside the Gaussian-map and ABC ablations) and one of the recipe it replaced (the same command with the
old recipe's keys written out). Each row gives the OT filter's wall time per run and per run-update (every
run of a seed shares one stacked training; one core each, two runs at a time), its model simulations,
and its accuracy with 95% bootstrap intervals over the simulations. Written to
outputs/update-cost/<time>/ and, with --docs, to a dated page.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass
from pathlib import Path

from protocol import EVALUATION_SEEDS, FILTER_LABELS, cell, interval, pool, run_filter
from seed_tables import parse_script_args, run_jobs, write_docs_page


@dataclass
class Case:
    title: str
    base: list[str]
    setup: str
    seeds: list[int]
    #: the keys of the recipe that the shipped one replaced (the recipe of commit 213e1bb)
    before: list[str]
    #: the filters of the shipped recipe's run: the OT filter and its ablations (and the reference)
    filters: list[str]
    #: (summary key, label, whether the per-run values are mean squares)
    metrics: list[tuple[str, str, bool]]
    #: a sentence on what changed
    change: str


CASES = {
    "s1": Case(
        title="S1 dynamic (known velocity)", base=["model=s1_dynamic", "~filter.u_assumed.unknown"], setup="known",
        seeds=EVALUATION_SEEDS[:4],
        before=["filter.gaussian_part=false", "filter.recentre=false", "filter.train_every=1",
                "filter.iterations_first=1000", "optimizer.iterations=100"],
        filters=["ot", "gaussian", "abc", "exact"],
        metrics=[("angle_rmse", "angle RMSE", True), ("ed_over_floor", "ED / floor", False)],
        change=("before: the network alone, trained at every update (1000 iterations at the first, 100 warm-started "
                "after); now: the Gaussian OT map in the chart plus the network's checked correction, trained at "
                "updates 1, 6, 11, 16 (100 iterations, then 20) and reused between, on the same localised prior")),
    "localization": Case(
        title="SE(2) localization, N = 100",
        base=["model=se2_localization", "filter.particles=100", "filter.simulations=30"], setup="default",
        seeds=EVALUATION_SEEDS[:1],
        before=["filter.train_every=1", "filter.iterations_first=200", "optimizer.iterations=50"],
        filters=["ot", "gaussian"],
        metrics=[("heading_rmse", "heading RMSE (deg)", True), ("position_rmse", "position RMSE (m)", True),
                 ("nees", "NEES", False)],
        change=("before: the network's correction trained at every GPS update (200 iterations at the first, 50 "
                "warm-started after); now: trained at updates 1, 6, 11, ... (40 iterations, then 10) and reused "
                "between, the Gaussian part refitted and the correction checked at every update")),
}


def run_case(case: Case, variant: str, seed: int, root: Path, extra: list[str]) -> dict:
    args = [*case.base, f"seed={seed}", *extra]
    if variant == "before":
        refs = [f for f in case.filters if f == "exact"]   # the reference the ED needs
        args += [*case.before, f"filter.filters=[{','.join(['ot', *refs])}]"]
    else:
        args += [f"filter.filters=[{','.join(case.filters)}]"]
    print(f"  {case.title}, {variant}, seed {seed}", flush=True)
    return run_filter(args, root / f"{variant}_seed{seed}")


def rows(case: Case, results: dict[str, list[dict]]) -> tuple[list[str], dict]:
    """The case's table (markdown lines) and its numbers."""
    head = ["filter", "s / run", "s / run-update", "simulations / run", *[lab for _, lab, _ in case.metrics],
            "corrections dropped"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    numbers = {}
    entries = [("before", "ot", "OT, the recipe it replaced"), ("after", "ot", "OT, shipped recipe")]
    entries += [("after", f, FILTER_LABELS.get(f, f)) for f in case.filters if f not in ("ot", "exact")]
    for variant, name, label in entries:
        runs = [m for m in results[variant] if "error" not in m]
        if not runs:
            continue
        setups = [m["setups"][case.setup] for m in runs]
        wall = sum(s["compute"][name]["wall_s_per_run"] * m["simulations"] for s, m in zip(setups, runs))
        n_runs = sum(m["simulations"] for m in runs)
        updates = setups[0]["diagnostics"][name]["updates"]
        costs = setups[0]["compute"][name]
        sims = costs["propagations"] + costs["readings"]
        stats = {k: interval(pool(runs, case.setup, name, k), rms=rms) for k, _, rms in case.metrics}
        dropped = setups[0]["diagnostics"][name].get("gaussian_kept")
        per_run = wall / n_runs
        numbers[f"{variant}/{name}"] = {"s_per_run": per_run, "s_per_run_update": per_run / updates,
                                        "updates": updates, "simulations_per_run": sims, "runs": n_runs,
                                        **{k: list(v) for k, v in stats.items()}, "dropped": dropped}
        lines.append("| " + " | ".join([label, f"{per_run:.3g}", f"{per_run / updates:.3g}", f"{sims:.3g}",
                                         *[cell(stats[k]) for k, _, _ in case.metrics],
                                         "–" if dropped is None else f"{dropped:.2f}"]) + " |")
    return lines, numbers


def verdict(case: Case, numbers: dict) -> str:
    before, after = numbers.get("before/ot"), numbers.get("after/ot")
    if not before or not after:
        return "Not every run finished."
    ratio = before["s_per_run_update"] / after["s_per_run_update"]
    parts = [f"The shipped OT filter costs {after['s_per_run_update']:.3g} s per run-update against "
             f"{before['s_per_run_update']:.3g} s for the recipe it replaced ({ratio:.1f}x less)."]
    for key, label, _ in case.metrics:
        b, a = before[key], after[key]
        inside = b[1] <= a[0] <= b[2]
        side = "within" if inside else ("below" if a[0] < b[1] else "above")
        parts.append(f"{label}: {a[0]:.3g} [{a[1]:.3g}, {a[2]:.3g}] against {b[0]:.3g} [{b[1]:.3g}, {b[2]:.3g}], "
                     f"{side} the replaced recipe's interval.")
    gauss = numbers.get("after/gaussian")
    if gauss:
        key, label, _ = case.metrics[-1] if case.metrics[-1][0] != "nees" else case.metrics[0]
        g, a = gauss[key], after[key]
        overlap = not (g[2] < a[1] or a[2] < g[1])
        parts.append(f"Its Gaussian map alone ({gauss['s_per_run']:.3g} s a run) scores {label} {g[0]:.3g} "
                     f"[{g[1]:.3g}, {g[2]:.3g}]: " + ("within the OT filter's interval, so the network's "
                                                     "correction adds nothing measurable here." if overlap else
                                                     "outside the OT filter's interval."))
    return " ".join(parts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    a, root, t0 = parse_script_args(ap, "filter", "outputs/update-cost")
    jobs = [(name, variant, seed) for name in a.cases for variant in ("before", "after") for seed in CASES[name].seeds]
    # the long runs first, so that two at a time end together
    jobs.sort(key=lambda j: j[1] != "before")
    done = run_jobs(lambda job, _: run_case(CASES[job[0]], job[1], job[2], root / job[0], a.overrides),
                    [(j, 0) for j in jobs], a.jobs)
    out = ["The OT filter's cost per update on CPU, before and after the amortised recipes "
           "(`filter.train_every`: the networks train at every k-th update and the updates between reuse them; "
           "with `filter.gaussian_part` each update refits the Gaussian map and checks the reused correction "
           "against it on held-out pairs, zeroing it where it loses). Seconds are the OT filter's own wall time, "
           "one core per run of `otm filter`, two runs at a time; a run-update is one measurement of one "
           "simulated run (the runs of a seed train as one stack). \"Corrections dropped\": the share of "
           "(update, run) checks whose learned correction lost to the Gaussian map.", ""]
    payload = {}
    for name in a.cases:
        case = CASES[name]
        results = {"before": [], "after": []}
        for job, m in zip(jobs, done):
            if job[0] == name:
                results[job[1]].append(m)
        lines, numbers = rows(case, results)
        payload[name] = numbers
        out += [f"## {case.title}", "", verdict(case, numbers), "",
                f"Seeds {', '.join(map(str, case.seeds))} (evaluation seeds), `otm filter {' '.join(case.base)}`; "
                f"{case.change} (the replaced recipe: `{' '.join(case.before)}`).", "", *lines, ""]
    table = "\n".join(out)
    (root / "update-cost.md").write_text(table)
    (root / "update-cost.json").write_text(json.dumps(payload, indent=2))
    print(table)
    if a.docs:
        write_docs_page(a.docs, "The OT filter's cost per update: `make update-cost`", "", table, "make update-cost",
                        time.perf_counter() - t0)


if __name__ == "__main__":
    main()
