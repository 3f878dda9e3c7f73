"""Map error against known optimal maps (L2-UVP): `make map-benchmark` (ARGS="--cases s1_jump t8 -- key=value").

For each case of :func:`otm.transport.known_maps.benchmark_cases` every estimator gets the same
training samples (``--n-train`` of P and of Q, independent, seed ``--seed``) and is scored on fresh
source points that no training or selection saw:

* ``gradient``: the learned map of the Python API, ``fit_transport(...).forward`` = exp(-grad phi),
  with the default settings (``-- key=value`` overrides them: any fit_transport keyword);
* ``backward``: its exp(-U), scored on y = T*(x) against x (Var(P) in the UVP);
* ``semi_discrete`` / ``semi_discrete_refined``: the c-transform argmin over the first map.atoms target
  samples with the LP potential balanced on the first map.sources source samples (MapSettings' defaults),
  and its Newton refinement on the learned U;
* ``empirical`` (S1): the exact OT map between the training samples themselves (otm.transport.exact_solvers);
* ``identity`` and ``random`` (each x sent to an independent target draw): what the metric says for
  trivial maps (random: about 200%).

Columns: L2-UVP = 100 E d(T(x), T*(x))^2 / Var(Q) with Var(Q) = E d(Y, Y')^2 / 2; p95: the 95th
percentile of d(T(x), T*(x)); cost / exact: E c(x, T(x)) / E c(x, T*(x)); train seconds (one thread).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import shlex
import subprocess
import sys
import time
from datetime import datetime
from pathlib import Path

import numpy as np
import torch

from protocol import cell, interval

from otm.transport import exact_solvers as exact_ot
from otm.api import fit_transport
from otm.settings import MapSettings
from otm.transport.known_maps import (KnownMapProblem, PotentialProblem, benchmark_cases, cyclical_monotonicity,
                                      score_map)
from otm.transport.semi_discrete import SemiDiscreteMap, balanced_potential

MAPS = ("gradient", "backward", "semi_discrete", "semi_discrete_refined", "empirical", "identity", "random")
log = logging.getLogger("map_benchmark")


def _parse_value(text: str):
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return {"true": True, "false": False, "none": None}.get(text.lower(), text)


def run_case(name: str, seed: int, n_train: int, n_eval: int, options: dict, maps: tuple[str, ...]) -> dict:
    """Train on one case and score every map of ``maps``: {map: {uvp, p95, cost_ratio}, ...}."""
    case = benchmark_cases()[name]
    problem: KnownMapProblem = case.build()
    m = problem.manifold
    g = torch.Generator().manual_seed(seed)
    p_train, q_train = problem.sample_source(n_train, g), problem.sample_target(n_train, g)
    x, tx = problem.sample_pairs(n_eval, torch.Generator().manual_seed(10_000 + seed))
    var_q, var_p = problem.target_variance(), problem.source_variance()
    cost = problem.exact_cost()
    check = cyclical_monotonicity(m, problem.optimal_map, x[:20_000], torch.Generator().manual_seed(seed))
    bound = problem.potential.hessian_bound() if isinstance(problem, PotentialProblem) else None
    out = {"case": name, "kind": case.kind, "listed": case.listed, "description": case.description, "seed": seed,
           "manifold": m.name, "dim": m.tangent_dim, "n_train": n_train, "n_eval": n_eval, "var_target": var_q,
           "var_source": var_p, "exact_cost": cost, "check_violations": check.violations,
           "check_cycles": check.cycles, "hessian_bound": bound, "options": options, "commit": _commit(),
           "maps_requested": list(maps), "maps": {}}

    def score(label, mapped, train_s=None):
        s = score_map(m, x, mapped, tx, var_q, cost).as_dict()
        s["train_s"] = train_s
        out["maps"][label] = s
        log.info("%s %s: UVP %.3f%%, p95 %.4f, cost %.4f", name, label, s["uvp"], s["p95"], s["cost_ratio"])

    if "identity" in maps:
        score("identity", x)
    if "random" in maps:
        score("random", problem.sample_target(n_eval, torch.Generator().manual_seed(20_000 + seed)))
    fit = None
    if {"gradient", "backward", "semi_discrete_refined"} & set(maps):
        t0 = time.perf_counter()
        fit = fit_transport(m, p_train, q_train, seed=seed, threads=1, progress=False, **options)
        train_s = time.perf_counter() - t0
        out["fit_train_s"] = train_s
        if "gradient" in maps:
            score("gradient", torch.cat([fit.forward(b) for b in torch.split(x, 8192)]), train_s)
        if "backward" in maps:
            back = torch.cat([fit.backward(b) for b in torch.split(tx, 8192)])
            s = score_map(m, tx, back, x, var_p, cost).as_dict()
            s["train_s"] = train_s
            out["maps"]["backward"] = s
            log.info("%s backward: UVP %.3f%%", name, s["uvp"])
    if {"semi_discrete", "semi_discrete_refined"} & set(maps):
        ms = MapSettings()
        t0 = time.perf_counter()
        atoms = q_train[:ms.atoms]
        psi = balanced_potential(m, p_train[:ms.sources], atoms)
        lp_s = time.perf_counter() - t0
        if "semi_discrete" in maps:
            score("semi_discrete", SemiDiscreteMap(m, atoms, psi)(x), lp_s)
        if "semi_discrete_refined" in maps and fit is not None:
            refined = SemiDiscreteMap(m, atoms, psi, fit.field, ms.refine_steps)
            score("semi_discrete_refined", torch.cat([refined(b) for b in torch.split(x, 8192)]),
                  lp_s + out["fit_train_s"])
    if "empirical" in maps and exact_ot.exact_solver(m) is not None:
        t0 = time.perf_counter()
        _, fmap = exact_ot.exact_transport(m, p_train, q_train)  # the training samples, no fresh draws
        score("empirical", fmap(x), time.perf_counter() - t0)
    return out


#: how the cases are built and checked (the page's text)
CASES_TEXT = """\
Every case is a pair (P, Q) whose optimal map T* for c = d^2 / 2 is known (otm/transport/known_maps.py).
On S1, T*(x) = G^-1(F(x) - alpha*) mod 2pi, the optimally shifted monotone rearrangement, from the densities
(F closed-form, G^-1 on a grid of 2^20 points, alpha* the root of int (T(x) - x) dx = 0 on that grid); a jump
case has Q nearly empty on an arc, so T* jumps across it at a split point in P's bulk; a contract case maps a
wide P onto a narrow Q, splitting at Q's cut locus. Elsewhere T*(x) = exp_x(-grad phi*(x)) for
phi* = <c, embed(x)> + scale * sum_k a_k cos(<w_k, embed(x)> + b_k), and Q = T*#P. On the flat manifolds
(SE(2) with its product metric, T^d, R^n) phi* is c-concave iff Hess phi* <= I everywhere; the Hessian bound
column is a bound on |Hess phi*| over the whole manifold from the coefficients (< 1: certified). On SO(3) the
column is empty: there a C^2-small potential is c-concave (McCann 2001), and the check below is the evidence.
Cyclical monotonicity: sum_i c(x_i, T*(x_i)) <= sum_i c(x_i, T*(x_sigma(i))) on 20,000 random cycles each of 2, 3
and 5 source points and 20,000 pairs (x, exp_x(r v)) at each r in 0.01, 0.1, 0.3 (a violation: a gain above
1e-9 of the cycle's cost). The check fails where it should: a potential scaled up past Hess = I, or a quantile map
with the wrong shift (tests/test_known_maps.py). Var(Q) = E d(Y, Y')^2 / 2: on S1 by quadrature of its density,
elsewhere on 2^21 independent pairs."""


#: what the over-seeds table says (the page's text)
OVER_SEEDS_TEXT = """\
Each seed draws its own training samples, so the bars above compare two estimates from the same samples once.
On a jump or contract case a map's UVP is mostly the mass it sends to the wrong side of the split, and the split
is known from n samples only to about n^-1/2 in mass, for every estimator: on a seed where the semi-discrete
map's split happens to land nearer, it wins. The table gives each case's mean over its seeds, the mean paired
difference (learned minus semi-discrete, the same samples on each seed), each with its 95% bootstrap interval
over the seeds, and the seeds on which the learned map scored at most the semi-discrete map's UVP."""


def _fmt(v, digits):
    return "–" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{digits}f}"


def case_table(results: list[dict]) -> str:
    """One row per case: what it is, Var(Q), the exact cost and its optimality checks."""
    lines = ["| case | kind | manifold | P, Q or T* | Var(Q) | exact cost | Hessian bound | cyclical monotonicity |",
             "|---|---|---|---|---|---|---|---|"]
    seen = set()
    for r in results:
        if r["case"] in seen:
            continue
        seen.add(r["case"])
        kind = r["kind"] + ("" if r["listed"] else ", unlisted")
        bound = "–" if r["hessian_bound"] is None else f"{r['hessian_bound']:.2f}"
        check = f"{r['check_violations'] * r['check_cycles']:.0f} of {r['check_cycles']} cycles violated"
        lines.append(f"| {r['case']} | {kind} | {r['manifold']}{r['dim'] if r['manifold'] in ('torus', 'euclidean') else ''}"
                     f" | {r['description']} | {r['var_target']:.4f} | {r['exact_cost']:.4f} | {bound} | {check} |")
    return "\n".join(lines)


def table(results: list[dict], maps: tuple[str, ...]) -> str:
    """The markdown table: one row per case and map."""
    lines = ["| case | kind | map | L2-UVP (%) | p95 error | cost / exact | train (s) |",
             "|---|---|---|---|---|---|---|"]
    for r in results:
        kind = r["kind"] + ("" if r["listed"] else ", unlisted")
        for label in maps:
            s = r["maps"].get(label)
            if s is None:
                continue
            lines.append(f"| {r['case']} (seed {r['seed']}) | {kind} | {label} | {_fmt(s['uvp'], 3)} | "
                         f"{_fmt(s['p95'], 4)} | {_fmt(s['cost_ratio'], 4)} | {_fmt(s['train_s'], 0)} |")
    return "\n".join(lines)


def bars(results: list[dict]) -> str:
    """Each acceptance bar of the learned map, per case: met or not, with the numbers."""
    lines = ["| case | bar | learned | limit | met |", "|---|---|---|---|---|"]
    for r in results:
        mp = r["maps"]
        if "gradient" not in mp:
            continue
        uvp = mp["gradient"]["uvp"]
        name = f"{r['case']} (seed {r['seed']})"
        rows = []
        if r["kind"] == "smooth":
            limit = 1.0 if r["manifold"] in ("torus", "euclidean") else 0.3
            rows.append(("UVP, smooth", uvp, limit))
            if "backward" in mp:
                rows.append(("backward UVP, smooth", mp["backward"]["uvp"], 2.0))
        elif "empirical" in mp:
            rows.append(("UVP <= 2 x empirical + 1", uvp, 2 * mp["empirical"]["uvp"] + 1))
        if "semi_discrete" in mp:
            rows.append(("UVP <= semi_discrete", uvp, mp["semi_discrete"]["uvp"]))
        for bar, value, limit in rows:
            lines.append(f"| {name} | {bar} | {value:.3f} | {limit:.3f} | {'yes' if value <= limit else '**no**'} |")
    return "\n".join(lines)


def over_seeds(results: list[dict]) -> str:
    """Per case run on several seeds: the learned map's and the semi-discrete map's mean UVP, the mean of
    their paired difference (each seed's same training samples), each with its 95% bootstrap interval
    over the seeds, and on how many seeds the learned map's UVP was at most the semi-discrete map's."""
    by_case: dict[str, list[dict]] = {}
    for r in results:
        if {"gradient", "semi_discrete"} <= set(r["maps"]):
            by_case.setdefault(r["case"], []).append(r)
    lines = ["| case | seeds | learned UVP | semi_discrete UVP | learned - semi_discrete | seeds learned <= "
             "semi_discrete |", "|---|---|---|---|---|---|"]
    for case, runs in by_case.items():
        if len(runs) < 2:
            continue
        learned = np.array([r["maps"]["gradient"]["uvp"] for r in runs])
        semi = np.array([r["maps"]["semi_discrete"]["uvp"] for r in runs])
        seeds = ", ".join(str(r["seed"]) for r in runs)
        lines.append(f"| {case} | {seeds} | {cell(interval(learned))} | {cell(interval(semi))} | "
                     f"{cell(interval(learned - semi))} | {int((learned <= semi).sum())} of {len(runs)} |")
    return "\n".join(lines) if len(lines) > 2 else ""


def _commit() -> str:
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True,
                               text=True).stdout.strip()
        return rev.stdout.strip() + (" (with uncommitted changes)" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _maps_of(result: dict) -> set[str]:
    """The maps a result answers for: those its run was asked for (``empirical`` stands where no exact
    solver exists; results without the list: the maps it scored, and empirical off the circle)."""
    if "maps_requested" in result:
        return set(result["maps_requested"])
    return set(result["maps"]) | ({"empirical"} if result["manifold"] != "s1" else set())


def _earlier_results(path: Path) -> dict:
    """The results already in ``path`` (one JSON object a line), by (case, seed, n_train, n_eval, options)."""
    out = {}
    if path.is_file():
        for line in path.read_text().splitlines():
            if line.strip():
                r = json.loads(line)
                out[(r["case"], r["seed"], r["n_train"], r["n_eval"], json.dumps(r["options"], sort_keys=True))] = r
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    cases = benchmark_cases()
    ap.add_argument("--cases", nargs="+", default=None, choices=list(cases), metavar="CASE",
                    help=f"default: all ({', '.join(cases)})")
    ap.add_argument("--listed-only", action="store_true", help="only the listed (development) cases")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--n-train", type=int, default=10_000)
    ap.add_argument("--n-eval", type=int, default=50_000)
    ap.add_argument("--maps", nargs="+", default=list(MAPS), choices=MAPS)
    ap.add_argument("--json", type=Path, default=Path("outputs/map-benchmark/results.jsonl"),
                    help="each case's result is appended to this file as one JSON line, and a rerun takes the "
                         "results already there for the same case, seed, sizes and overrides (default: %(default)s)")
    ap.add_argument("--fresh", action="store_true", help="rerun every case, reusing nothing from --json")
    ap.add_argument("--docs", type=Path, help="write the page (e.g. docs/map-benchmark.md)")
    ap.add_argument("--title", default="Map error against known optimal maps (L2-UVP)", help="the page's title")
    ap.add_argument("overrides", nargs="*", help="fit_transport keywords after --, as key=value")
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    options = {k: _parse_value(v) for k, v in (o.split("=", 1) for o in args.overrides)}
    names = args.cases or [n for n, c in cases.items() if c.listed or not args.listed_only]
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    done = {} if args.fresh else _earlier_results(args.json)
    results, reused = [], 0
    for name in names:
        for seed in args.seeds:
            key = (name, seed, args.n_train, args.n_eval, json.dumps(options, sort_keys=True))
            if key in done and set(args.maps) <= _maps_of(done[key]):
                results.append(done[key])
                reused += 1
                log.info("%s seed %d: the result in %s (commit %s)", name, seed, args.json,
                         done[key].get("commit", "unrecorded"))
                continue
            r = run_case(name, seed, args.n_train, args.n_eval, options, tuple(args.maps))
            results.append(r)
            args.json.parent.mkdir(parents=True, exist_ok=True)
            with args.json.open("a") as f:
                f.write(json.dumps(r) + "\n")
    text = table(results, tuple(args.maps))
    print(text)
    print()
    print(bars(results))
    seeds_text = over_seeds(results)
    if seeds_text:
        print()
        print(seeds_text)
    if args.docs:
        argv = sys.argv[1:]
        if "--json" in argv:  # where this run kept its raw results is not part of the command
            i = argv.index("--json")
            argv = argv[:i] + argv[i + 2:]
        cmd = " ".join(["python scripts/map_benchmark.py", shlex.join(argv)])
        commits = sorted({r.get("commit", "unrecorded") for r in results})
        train_min = sum(r.get("fit_train_s") or 0.0 for r in results) / 60
        origin = (f"{reused} of the {len(results)} results were taken from earlier runs of the script "
                  f"(`--json`; `--fresh` reruns them); the results' commits: {', '.join(commits)}. "
                  if reused else "")
        page = [f"# {args.title}", "",
                f"Written by `{cmd}` on {datetime.now():%Y-%m-%d %H:%M}, commit {_commit()}, one torch thread, "
                f"{(time.perf_counter() - t0) / 60:.1f} min wall. {origin}The learned maps trained "
                f"{train_min:.0f} min in all.", "", __doc__.split("\n\n", 1)[1].strip(), "",
                "## The cases", "", CASES_TEXT, "", case_table(results), "", "## The maps", "", text, "",
                "## The bars", "", bars(results), ""]
        if seeds_text:
            page += ["### Over seeds", "", OVER_SEEDS_TEXT, "", seeds_text, ""]
        args.docs.write_text("\n".join(page))


if __name__ == "__main__":
    main()
