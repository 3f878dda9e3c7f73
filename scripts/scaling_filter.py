"""Filtering on T^d as d grows: `make scaling-filter` (ARGS="--dims 1 2 -- key=value").

Runs `otm filter model=torus_dynamic model.dim=<d> filter.particles=<N>` over d in --dims at
N = --n (default d in {1, 2, 4, 8, 16} at N = 1000) and over N in --particles at d = --dim-for-n
(default N in {100, 300, 1000, 3000} at d = 8), two runs at a time with one torch thread each.
Every run has the OT filter, SIR, the EnKF and the exact product grid filter on the same 10
simulations. Writes outputs/scaling-filter/<timestamp>/scaling_filter.md, .json and scaling.png:
the time-averaged MSE of the estimate of mean_i d(theta_i, 0), its excess over the exact filter's,
the energy distance of each filter's particles to exact posterior draws over its noise floor, and
SIR's effective sample size; then the issue's comparisons, each with its numbers.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

from seed_tables import parse_script_args, run_jobs, write_docs_page

FILTERS = ("ot", "sir", "enkf", "exact")
DOCS_TITLE = "Filtering on the torus T^d as the dimension grows"
DOCS_INTRO = ("d independent copies of the paper's dynamic S1 example (range sensor, ell = 0.5, noise std 0.1, "
              "process std 0.1, u = 0.1 known, uniform prior, 20 steps, 10 simulations): the filters see a "
              "d-dimensional state and reading; the exact filter is the product of d grid filters (2048 cells "
              "each). MSE: the time-averaged squared error of each filter's estimate of f = mean_i d(theta_i, 0) "
              "against the truth; excess: over the exact filter's (the floor). ED / floor: the energy distance "
              "(chordal, on T^d) of each filter's particles to as many exact posterior draws, over its noise floor "
              "2 E|X - X'| / N, averaged over the ticks 1, 5, 10, 20. ESS: SIR's effective sample size before "
              "resampling, mean over all updates and simulations.")


def run_one(d: int, n: int, seed: int, extra: list[str], root: Path) -> dict:
    run_dir = root / f"d{d}_n{n}"
    cmd = [sys.executable, "-m", "otm", "filter", "model=torus_dynamic", f"model.dim={d}", f"filter.particles={n}",
           f"seed={seed}", "threads=1", *extra, f"hydra.run.dir={run_dir}"]
    metrics = run_dir / "metrics.json"
    if not (metrics.is_file() and json.loads(metrics.read_text()).get("status") == "finished"):
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            sys.stderr.write(proc.stderr[-2000:])
            return {"d": d, "n": n, "error": proc.returncode}
    m = json.loads(metrics.read_text())
    (s,) = m["setups"].values()
    ed = {k: statistics.mean(v for v in ticks.values() if v is not None) for k, ticks in s["ed_over_floor"].items()}
    # the energy distance beyond the noise floor of N points: what a perfect sampler of any N has at 0,
    # so filters with different N compare on it
    ed_excess = {k: statistics.mean(v - s["ed_floor"][k][t] for t, v in ticks.items())
                 for k, ticks in s["energy_distance"].items()}
    ess = s.get("diagnostics", {}).get("sir", {}).get("ess", [])
    row = {"d": d, "n": n, "run_dir": str(run_dir), "wall_s": m["wall_time_s"], "mse": s["mse_time_avg"],
           "excess": s["excess_mse_time_avg"], "ed_over_floor": ed, "ed_over_floor_ticks": s["ed_over_floor"],
           "ed_excess": ed_excess,
           "sir_ess": statistics.mean(ess) if ess else None, "sir_ess_min": min(ess) if ess else None,
           "filter_s": m.get("filter_time_s", {})}
    print(f"  d = {d}, N = {n}: " + "; ".join(f"{k} MSE {row['mse'][k]:.4f}" for k in row["mse"])
          + "; ED/floor " + ", ".join(f"{k} {v:.1f}" for k, v in ed.items()) + f"  ({row['wall_s']:.0f} s)",
          flush=True)
    return row


def verdicts(rows: list[dict], n_main: int, d_main: int) -> list[str]:
    """The issue's comparisons, each with the numbers it compares."""
    by = {(r["d"], r["n"]): r for r in rows if "error" not in r}
    out = []
    r1 = by.get((1, n_main))
    if r1:
        floor_ok = all(r1["mse"]["exact"] <= r1["mse"][k] for k in ("ot", "sir", "enkf"))
        out.append(f"- d = 1: exact MSE {r1['mse']['exact']:.4f} {'at or below' if floor_ok else 'NOT at or below'} "
                   f"every filter's (OT {r1['mse']['ot']:.4f}, SIR {r1['mse']['sir']:.4f}, "
                   f"EnKF {r1['mse']['enkf']:.4f})")
    for d in (8, 16):
        r = by.get((d, n_main))
        if not r:
            continue
        ex, ed = r["excess"], r["ed_over_floor"]
        ok_ex = ex["ot"] < ex["sir"] and ex["ot"] < ex["enkf"]
        ok_ed = ed["ot"] < ed["sir"] and ed["ot"] < ed["enkf"]
        line = (f"- d = {d}, N = {n_main}: OT excess MSE {ex['ot']:.4f} vs SIR {ex['sir']:.4f}, EnKF {ex['enkf']:.4f} "
                f"({'below both' if ok_ex else 'not below both'}); ED/floor OT {ed['ot']:.1f} vs SIR {ed['sir']:.1f}, "
                f"EnKF {ed['enkf']:.1f} ({'below both' if ok_ed else 'not below both'})")
        if d == 16:
            half = ex["ot"] <= 0.5 * ex["sir"]
            line += f"; OT excess {'at most' if half else 'more than'} half of SIR's"
        out.append(line)
    a, b = by.get((d_main, 300)), by.get((d_main, 3000))
    if a and b:
        ok = a["excess"]["ot"] <= b["excess"]["sir"] and a["ed_excess"]["ot"] <= b["ed_excess"]["sir"]
        out.append(f"- d = {d_main}: OT with N = 300 vs SIR with N = 3000: excess MSE {a['excess']['ot']:.4f} vs "
                   f"{b['excess']['sir']:.4f}, energy distance beyond the floor {a['ed_excess']['ot']:.4f} vs "
                   f"{b['ed_excess']['sir']:.4f} ({'matches or beats on both' if ok else 'does not match on both'})")
    return out


def plot(rows: list[dict], n_main: int, d_main: int, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = [r for r in rows if "error" not in r]
    if not ok:
        return
    colors = {"ot": "tab:blue", "sir": "tab:orange", "enkf": "tab:green", "exact": "black"}
    fig, ax = plt.subplots(1, 4, figsize=(17, 4.0))
    dims = sorted({r["d"] for r in ok if r["n"] == n_main})
    ns = sorted({r["n"] for r in ok if r["d"] == d_main})
    byd = {r["d"]: r for r in ok if r["n"] == n_main}
    byn = {r["n"]: r for r in ok if r["d"] == d_main}
    for k in FILTERS:
        style = dict(color=colors[k], marker="o", ls="--" if k == "exact" else "-", label=k.upper())
        ax[0].plot(dims, [byd[d]["mse"][k] for d in dims], **style)
        if k != "exact":
            ax[1].plot(dims, [byd[d]["ed_over_floor"][k] for d in dims], **style)
            ax[2].plot(ns, [byn[n]["excess"][k] for n in ns], **style)
    ax[3].plot(dims, [byd[d]["sir_ess"] for d in dims], color=colors["sir"], marker="o", label="mean")
    ax[3].plot(dims, [byd[d]["sir_ess_min"] for d in dims], color=colors["sir"], marker="x", ls=":", label="min")
    ax[0].set(xlabel="d", ylabel="time-averaged MSE of f", xscale="log", title=f"MSE vs d (N = {n_main}); exact = floor")
    ax[1].set(xlabel="d", ylabel="ED / noise floor", xscale="log", yscale="log",
              title="energy distance to exact posterior")
    ax[2].set(xlabel="N", ylabel="excess MSE over exact", xscale="log", title=f"excess MSE vs N (d = {d_main})")
    # an excess can be slightly negative (SIR near exact, Monte-Carlo noise): log above 1e-3, linear below
    ax[2].set_yscale("symlog", linthresh=1e-3)
    ax[3].set(xlabel="d", ylabel="SIR ESS", xscale="log", yscale="log", title=f"SIR effective sample size (N = {n_main})")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--dims", type=int, nargs="+", default=[1, 2, 4, 8, 16])
    ap.add_argument("--n", type=int, default=1000, help="particles of the sweep over d")
    ap.add_argument("--particles", type=int, nargs="+", default=[100, 300, 1000, 3000])
    ap.add_argument("--dim-for-n", type=int, default=8, help="d of the sweep over N")
    ap.add_argument("--seed", type=int, default=0)
    a, root, t0 = parse_script_args(ap, "filter", "outputs/scaling-filter")
    grid = [(d, a.n) for d in a.dims] + [(a.dim_for_n, n) for n in a.particles if (a.dim_for_n, n) not in
                                         [(d, a.n) for d in a.dims]]
    # the large runs first, so two workers finish together
    order = sorted(grid, key=lambda dn: -dn[0] * dn[1])
    done = run_jobs(lambda _, dn: run_one(dn[0], dn[1], a.seed, a.overrides, root), [("", dn) for dn in order], a.jobs)
    by = {(r["d"], r["n"]): r for r in done}
    rows = [by[dn] for dn in grid]
    head = ("| d | N | MSE OT / SIR / EnKF / exact | excess OT / SIR / EnKF | ED/floor OT / SIR / EnKF "
            "| SIR ESS mean (min) | OT time (s) | run wall (s) |")
    lines = [head, "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['d']} | {r['n']} | failed (exit {r['error']}) | | | | | |")
            continue
        mse, ex, ed = r["mse"], r["excess"], r["ed_over_floor"]
        lines.append(f"| {r['d']} | {r['n']} | " + " / ".join(f"{mse[k]:.4f}" for k in FILTERS) + " | "
                     + " / ".join(f"{ex[k]:.4f}" for k in FILTERS[:3]) + " | "
                     + " / ".join(f"{ed[k]:.1f}" for k in FILTERS[:3])
                     + f" | {r['sir_ess']:.1f} ({r['sir_ess_min']:.1f}) | {r['filter_s'].get('ot', float('nan')):.0f} "
                     f"| {r['wall_s']:.0f} |")
    cmd = ("otm filter model=torus_dynamic model.dim=<d> filter.particles=<N> seed=" + str(a.seed) + " threads=1 "
           + " ".join(a.overrides))
    md = ("\n".join(lines + [""] + verdicts(rows, a.n, a.dim_for_n))
          + f"\n\nEach row `{cmd.strip()}`; runs in {root}; figure scaling.png there.\n")
    (root / "scaling_filter.md").write_text(md)
    (root / "scaling_filter.json").write_text(json.dumps({"runs": rows}, indent=2))
    plot(rows, a.n, a.dim_for_n, root / "scaling.png")
    print(md)
    if a.docs:
        write_docs_page(a.docs, DOCS_TITLE, DOCS_INTRO, md, "make scaling-filter", time.perf_counter() - t0)


if __name__ == "__main__":
    main()
