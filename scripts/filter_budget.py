"""Accuracy per second: every filter's error against its wall time and its model simulations, over a
sweep of budgets (`make filter-budget`).

    python scripts/filter_budget.py [--cases s1 torus8] [--docs docs/filter-budget.md] [-- key=value]

For each case, one `otm filter` run per budget point on the same simulations (the case's evaluation
seeds): the baselines at N = 10^2 .. 10^6 particles, the OT filter at a few particle counts and at a
fifth of its recipe's training iterations. Each point is the filter's headline error (and ED / floor
where the case has a reference) with its 95% bootstrap interval over the simulations, placed at the
filter's measured wall time and model simulations per run. Written to outputs/filter-budget/<time>/
(budget.md, budget.json, budget.png) and, with --docs, to a dated page there.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

from protocol import EVALUATION_SEEDS, FILTER_LABELS, interval, pool, run_filter
from seed_tables import run_jobs, shown_folder, write_docs_page

from otm.filtering.filters import REFERENCES

#: the OT filter at a fifth of its recipe's training iterations (first update, later updates)
FIFTH = "ot_fifth"
#: every filter's colour, the same in every panel
COLOURS = {"ot": "C3", FIFTH: "C1", "sir": "C0", "sir_reg": "C2", "sir_always": "C7", "sir_product": "C6",
           "enkf": "C4", "abc": "C5"}


@dataclass
class BudgetCase:
    title: str
    #: the case's overrides of `otm filter`
    base: list[str]
    #: the headline error (mode-aware) and, with a reference, its name among the filters
    error: str
    reference: str | None
    seeds: list[int]
    #: (particles, filters) of every run, or (particles, filters, tag) where one size needs several runs
    #: (each alone fits in memory); the OT filter's runs are at the sizes listed here
    points: list[tuple]
    #: the OT recipe's iterations (first update, later updates): the fifth-iterations run divides them
    iterations: tuple[int, int]
    #: the baselines the torus acceptance compares with ("the best SIR")
    best_of: tuple[str, ...] = ("sir", "sir_reg")


CHEAP_S1 = ["sir", "sir_reg", "sir_always", "enkf", "abc"]
CHEAP_TORUS = ["sir", "sir_reg", "sir_product", "enkf"]

#: the coupled tori's budgets: OT at three sizes, the baselines up to 10^6
TORUS_POINTS = [(250, ["ot", *CHEAP_TORUS]), (1000, ["ot", *CHEAP_TORUS]), (4000, ["ot", *CHEAP_TORUS]),
                (10_000, CHEAP_TORUS), (100_000, CHEAP_TORUS), (1_000_000, ["sir", "sir_reg", "sir_product"])]


def coupled_torus(dim: int, coupling: float, budgets: list[tuple]) -> BudgetCase:
    """The coupled T^dim (seed 1000, errors against the truth), the recipe's iterations 300 per 8 angles."""
    iterations = 300 * -(-dim // 8)
    return BudgetCase(f"coupled T^{dim} (coupling {coupling})",
                      ["model=torus_dynamic", f"model.dim={dim}", f"model.coupling={coupling}"], "angle", None,
                      EVALUATION_SEEDS[:1], budgets, iterations=(iterations, iterations))


CASES = {
    "s1": BudgetCase(
        "S1 dynamic (known velocity)", ["model=s1_dynamic", "~filter.u_assumed.unknown"], "angle", "exact",
        EVALUATION_SEEDS[:2],
        [(100, [*CHEAP_S1, "exact"]), (250, ["ot", *CHEAP_S1, "exact"]), (1000, ["ot", *CHEAP_S1, "exact"]),
         (4000, ["ot", *CHEAP_S1, "exact"]), (10_000, [*CHEAP_S1, "exact"]),
         (100_000, ["sir", "sir_reg", "sir_always", "exact"]), (1_000_000, ["sir", "sir_reg", "sir_always", "exact"])],
        iterations=(1000, 100), best_of=("sir", "sir_reg", "sir_always")),
    "torus4": coupled_torus(4, 0.3, TORUS_POINTS),
    "torus8": coupled_torus(8, 0.3, TORUS_POINTS),
    "torus16": coupled_torus(16, 0.3, [(250, ["ot", *CHEAP_TORUS]), (1000, ["ot", *CHEAP_TORUS]),
                                       (10_000, CHEAP_TORUS), (100_000, CHEAP_TORUS),
                                       (1_000_000, ["sir"], "sir"), (1_000_000, ["sir_reg"], "sir_reg")]),
    # the OT filter at a fifth of its iterations (ahead of its full recipe on the T^16 case's seed), on two
    # other seeds; regularised SIR stops at 10^5 (at 10^6 it took over 25 minutes a seed on two busy cores)
    "torus16_more_seeds": replace(coupled_torus(16, 0.3, [
        (1000, CHEAP_TORUS), (10_000, CHEAP_TORUS), (100_000, CHEAP_TORUS), (1_000_000, ["sir"], "sir")]),
        seeds=EVALUATION_SEEDS[1:3], title="coupled T^16 (coupling 0.3), two more seeds"),
    # regularised SIR at 10^6 and d = 32 takes about 20 s a tick a run here: 3 x 10^5 is its largest point
    "torus32": coupled_torus(32, 0.3, [(1000, ["ot", *CHEAP_TORUS]), (10_000, CHEAP_TORUS), (100_000, CHEAP_TORUS),
                                       (300_000, ["sir_reg"], "sir_reg"), (1_000_000, ["sir"], "sir")]),
}


def weak_points(dim: int) -> list[tuple]:
    """The budgets at the second coupling strength: OT at N = 1000 (and its fifth), the baselines to 10^5,
    SIR at 10^6, and regularised SIR at 10^6 where it costs under half a minute a run (d <= 8)."""
    return [(1000, ["ot", *CHEAP_TORUS]), (10_000, CHEAP_TORUS), (100_000, CHEAP_TORUS), (1_000_000, ["sir"], "sir"),
            *([(1_000_000, ["sir_reg"], "sir_reg")] if dim <= 8 else [])]


CASES.update({f"torus{dim}_weak": coupled_torus(dim, 0.1, weak_points(dim)) for dim in (4, 8, 16, 32)})


def runs_of(case: BudgetCase) -> list[tuple[str, list[str]]]:
    """(folder name, overrides) of every run of the case, seed by seed."""
    out = []
    for seed in case.seeds:
        for n, filters, *tag in case.points:
            out.append((f"n{n}{''.join('_' + t for t in tag)}_seed{seed}", [*case.base, f"seed={seed}", f"filter.particles={n}",
                                             f"filter.filters=[{','.join(filters)}]"]))
        first, later = (max(1, i // 5) for i in case.iterations)
        out.append((f"n1000_fifth_seed{seed}", [*case.base, f"seed={seed}", "filter.particles=1000",
                                                f"filter.filters=[ot{',' + case.reference if case.reference else ''}]",
                                                f"filter.iterations_first={first}", f"optimizer.iterations={later}"]))
    return out


def points(case: BudgetCase, results: dict[str, dict]) -> dict[str, list[dict]]:
    """filter -> its budget points, cheapest first: N, seconds and simulations per run, and the pooled
    error and ED / floor (value, low, high) over the case's seeds."""
    by = {}
    for name, res in results.items():
        if "error" in res:
            continue
        setup = next(iter(res["setups"]))
        for f, c in res["setups"][setup]["compute"].items():
            if f in REFERENCES:
                continue
            key = FIFTH if "_fifth_" in name else f
            tag = name.rsplit("_seed", 1)[0]
            by.setdefault((key, tag), []).append(res)
    out: dict[str, list[dict]] = {}
    for (key, tag), ms in by.items():
        f = "ot" if key == FIFTH else key
        setup = next(iter(ms[0]["setups"]))
        costs = [m["setups"][setup]["compute"][f] for m in ms]
        point = {"particles": ms[0]["particles"],
                 "seconds": sum(c["wall_s_per_run"] for c in costs) / len(costs),
                 "simulations": sum(c["propagations"] + c["readings"] for c in costs) / len(costs),
                 "error": interval(pool(ms, setup, f, f"{case.error}_rmse"), rms=True),
                 "ed_over_floor": interval(pool(ms, setup, f, "ed_over_floor"))}
        out.setdefault(key, []).append(point)
    for key in out:
        out[key].sort(key=lambda p: p["seconds"])
    return out


def label(key: str) -> str:
    return "OT, a fifth of the iterations" if key == FIFTH else FILTER_LABELS.get(key, key)


def best_within(curves: dict[str, list[dict]], names, seconds: float) -> tuple[str, dict] | None:
    """The lowest-error point of the filters ``names`` that ran in at most ``seconds`` a run."""
    cands = [(k, p) for k in names for p in curves.get(k, []) if p["seconds"] <= seconds]
    return min(cands, key=lambda kp: kp[1]["error"][0]) if cands else None


def ahead_range(ot: list[dict], sirs: list[dict]) -> tuple[float, float] | None:
    """The widest range of budgets (seconds a run) over which some OT run within the budget has its
    interval below that of every SIR run within it, from OT's cheapest run to the costliest SIR run (past
    that SIR was not measured): (from, to), or None where OT is below nowhere."""
    if not ot or not sirs:
        return None
    first, last = min(p["seconds"] for p in ot), max(p["seconds"] for p in sirs)
    times = sorted({p["seconds"] for p in [*ot, *sirs] if first <= p["seconds"] <= last})

    def wins(t: float) -> bool:
        best = min((p["error"][2] for p in ot if p["seconds"] <= t), default=math.inf)
        return best < min((p["error"][1] for p in sirs if p["seconds"] <= t), default=math.inf)

    runs, start = [], None
    for lo, hi in zip(times, times[1:]):
        if wins(lo):
            start = lo if start is None else start
            runs.append((start, hi))
        else:
            start = None
    return max(runs, key=lambda r: r[1] / r[0]) if runs else None


def verdict(case: BudgetCase, curves: dict[str, list[dict]]) -> str:
    """Who is ahead at the OT filter's budgets: at each OT point, the best baseline that ran in no more time;
    and the range of budgets over which OT's best run that fits lies below every SIR run that fits."""
    ot = sorted([(k, p) for k in ("ot", FIFTH) for p in curves.get(k, [])], key=lambda kp: kp[1]["seconds"])
    others = [k for k in curves if k not in ("ot", FIFTH)]
    said = []
    for key, p in ot:
        best = best_within(curves, others, p["seconds"])
        if best is None:
            continue
        k, q = best
        e, f = p["error"], q["error"]
        how = ("OT is ahead" if e[2] < f[1] else f"{label(k)} is ahead" if f[2] < e[1]
               else "within each other's intervals")
        said.append(f"{label(key)} at N = {p['particles']:,} ({p['seconds']:.3g} s a run): {case.error} RMSE {e[0]:.3g} "
                    f"[{e[1]:.3g}, {e[2]:.3g}]; the best baseline in as much time, {label(k)} at N = "
                    f"{q['particles']:,} ({q['seconds']:.3g} s), {f[0]:.3g} [{f[1]:.3g}, {f[2]:.3g}]: {how}.")
    if not said:
        return "No OT run finished."
    # the torus acceptance: OT below the best SIR over a wall-time range of at least 3x
    sirs = [p for k in case.best_of for p in curves.get(k, [])]
    found = ahead_range([p for _, p in ot], sirs)
    span = found[1] / found[0] if found else 0.0
    where = f"from {found[0]:.3g} s to {found[1]:.3g} s a run" if found else ""
    best_ot = min((p for _, p in ot), key=lambda p: p["error"][0])
    match = [p for p in sirs if p["error"][0] <= best_ot["error"][0]]
    gap = (f" The best SIR ({', '.join(case.best_of)}) reaches OT's best error ({best_ot['error'][0]:.3g}) in "
           f"{min(p['seconds'] for p in match):.3g} s a run, against OT's {best_ot['seconds']:.3g} s."
           if match else " No SIR run reaches OT's best error.")
    head = (f"**OT lies below the best SIR over a {span:.2g}x range of wall time** ({where}: within each budget, "
            f"an OT run that fits has its interval below every {', '.join(case.best_of)} run that fits)." if span >= 3
            else f"OT's curve does not lie below the best SIR's over a 3x range of wall time "
                 f"({'nowhere' if not found else f'a {span:.2g}x range, {where}'}).")
    return head + gap + " " + " ".join(said)


def plot(cases: list[tuple[BudgetCase, dict]], path: Path) -> None:
    """A row per case: the headline error against seconds and against simulations a run (and ED / floor
    against seconds where there is a reference), one curve per filter with 95% intervals."""
    from otm.plots.style import figure, save

    cols = 3
    fig = figure("Accuracy per second", "each filter's error at several budgets, 95% intervals over the "
                 "simulations", (13.5, 0.6 + 3.0 * len(cases)))
    axes = fig.subplots(len(cases), cols, squeeze=False)
    for (case, curves), row in zip(cases, axes):
        panels = [("seconds", "error", f"{case.error} RMSE"), ("simulations", "error", f"{case.error} RMSE"),
                  ("seconds", "ed_over_floor", "ED / floor")]
        for ax, (x, y, ylabel) in zip(row, panels):
            if y == "ed_over_floor" and case.reference is None:
                ax.set_axis_off()
                ax.text(0.5, 0.5, "no reference posterior\n(errors against the truth only)", ha="center",
                        va="center", fontsize=8, transform=ax.transAxes)
                continue
            for k, pts in sorted(curves.items()):
                pts = [p for p in pts if math.isfinite(p[y][0]) and p[x] > 0]
                if not pts:
                    continue
                ot = k in ("ot", FIFTH)
                xs, v = [p[x] for p in pts], [p[y] for p in pts]
                ax.errorbar(xs, [t[0] for t in v], yerr=[[t[0] - t[1] for t in v], [t[2] - t[0] for t in v]],
                            marker="o" if k != FIFTH else "s", ms=4, capsize=2, lw=2.2 if ot else 1.2,
                            color=COLOURS.get(k, "C8"),
                            label=label(k))
            ax.set_xscale("log")
            if y == "ed_over_floor":
                ax.set_yscale("log")
                ax.axhline(1.0, color="0.5", lw=0.8, ls="--")
            ax.set_xlabel(f"{x} a run")
            ax.set_ylabel(ylabel)
            ax.set_title(case.title, fontsize=9)
        row[0].legend(fontsize=6)
    save(fig, path.parent, path.name)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="+", choices=sorted(CASES), default=list(CASES))
    ap.add_argument("--jobs", type=int, default=1, help="runs at once (1: timings on a quiet core)")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--docs", type=Path, default=None)
    ap.add_argument("--title", default="Accuracy per second: `make filter-budget`", help="the docs page's title")
    argv = sys.argv[1:]
    extra = argv[argv.index("--") + 1:] if "--" in argv else []
    a = ap.parse_args(argv[:argv.index("--")] if "--" in argv else argv)
    root = a.out or Path("outputs/filter-budget") / time.strftime("%Y-%m-%d_%H-%M-%S")
    root.mkdir(parents=True, exist_ok=True)
    t0, started = time.perf_counter(), time.time()
    jobs = [(c, name, args) for c in a.cases for name, args in runs_of(CASES[c])]
    done = run_jobs(lambda c, i: run_filter([*jobs[i][2], *extra], root / c / jobs[i][1]),
                    [(c, i) for i, (c, _, _) in enumerate(jobs)], a.jobs)
    results: dict[str, dict] = {}
    for (c, name, _), res in zip(jobs, done):
        results.setdefault(c, {})[name] = res
    sections, panels, payload = [], [], {}
    for c in a.cases:
        case = CASES[c]
        curves = points(case, results.get(c, {}))
        payload[c] = curves
        panels.append((case, curves))
        lines = [f"| filter | N | s / run | simulations / run | {case.error} RMSE | ED / floor |", "|---|---|---|---|---|---|"]
        for k, pts in sorted(curves.items()):
            for p in sorted(pts, key=lambda p: p["particles"]):
                e, d = p["error"], p["ed_over_floor"]
                ed = f"{d[0]:.3g} [{d[1]:.3g}, {d[2]:.3g}]" if math.isfinite(d[0]) else "–"
                lines.append(f"| {label(k)} | {p['particles']:,} | {p['seconds']:.3g} | {p['simulations']:.3g} | "
                             f"{e[0]:.3f} [{e[1]:.3f}, {e[2]:.3f}] | {ed} |")
        sections += [f"## {case.title}", "", verdict(case, curves), "",
                     f"Seeds {', '.join(map(str, case.seeds))} (evaluation seeds), `{' '.join(case.base)}`.", "",
                     *lines, ""]
    runs = [p for p in root.glob("*/*/metrics.json")]
    reused = sum(p.stat().st_mtime < started for p in runs)
    cmd = f"python scripts/filter_budget.py --cases {' '.join(a.cases)}"
    md = "\n".join(sections) + (f"\n`{cmd}`; runs in {shown_folder(root)}" + (f" ({reused} of {len(runs)} reused from earlier "
                                                                 f"invocations)" if reused else "") + ".\n")
    (root / "budget.md").write_text(md)
    (root / "budget.json").write_text(json.dumps(payload, indent=1))
    plot(panels, root / "budget.png")
    print(md)
    if a.docs:
        figure_path = a.docs.with_suffix(".png")
        shutil.copyfile(root / "budget.png", figure_path)
        intro = ("Which filter gives the best posterior for a time budget: each filter run at several budgets on the "
                 "same simulations (evaluation seeds), its headline error (per-angle RMSE of the mode-aware "
                 "posterior mean, signs kept) and, where an exact reference exists, its energy distance to it over "
                 "the floor, against its wall time and its model simulations (propagations and readings) per run, "
                 "one core each. The OT filter's budget is its particle count and its training iterations (a fifth "
                 "of the recipe's: `filter.iterations_first`, `optimizer.iterations`).")
        write_docs_page(a.docs, a.title, intro,
                        f"![Accuracy per second]({figure_path.name})\n\n{md}",
                        "make filter-budget" if a.cases == list(CASES) else f"{cmd} --docs {a.docs}",
                        time.perf_counter() - t0)


if __name__ == "__main__":
    main()
