"""Accuracy of the static filtering examples under the evaluation protocol: `make filter-accuracy`
(ARGS="--seeds 1000 1001 -- key=value").

Runs `otm filter model=<case> seed=<s> eval.sir_budgets=true` for each case and evaluation seed (each
seed draws its own true state and observation from the prior; scripts/protocol.py), in parallel with
one torch thread each, and writes outputs/filter-accuracy/<timestamp>/filter_accuracy.md and .json:
for each case the energy distance to the exact posterior over its noise floor of the OT filter, of
its localised prior alone (ABC: the draws the map moves), of SIR with as many particles, with as many
prior draws as the OT map simulated and with as many as fit in its training time, each the mean and
95% bootstrap interval over the seeds; the mode-mass gap, the seconds and the simulations.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from protocol import EVALUATION_SEEDS, cell, interval
from seed_tables import parse_script_args, run_jobs, shown_folder, write_docs_page

CASES = {"S1 static": ["model=s1_static", "model.y=null"],
         "SE(2) static": ["model=se2_static", "model.y=null"],
         "SO(3) static": ["model=so3_static"],
         # the paper's map, trained on the whole prior, on the same seeds (the shipped S1 and SO(3)
         # recipes localise the prior: filter.localise)
         "S1 static, whole prior": ["model=s1_static", "model.y=null", "filter.localise=1"],
         "SO(3) static, whole prior": ["model=so3_static", "filter.localise=1"]}
#: evaluation seeds (no recipe was tuned on them): 5 observations drawn from the prior on S1, 3 elsewhere
DEFAULT_SEEDS = {"S1 static": EVALUATION_SEEDS[:5], "SE(2) static": EVALUATION_SEEDS[:3],
                 "SO(3) static": EVALUATION_SEEDS[:3], "S1 static, whole prior": EVALUATION_SEEDS[:5],
                 "SO(3) static, whole prior": EVALUATION_SEEDS[:3]}


def _mode_gap(m: dict) -> float | None:
    mm = m.get("mode_mass")
    if not mm:
        return None
    return max(abs(a - b) for a, b in zip(mm["ot"], mm["exact"]))


#: the page `--docs` writes
DOCS_TITLE = 'Filtering accuracy: the static examples'
DOCS_INTRO = (
    "Energy distance of each filter's particles to exact posterior draws over its noise floor, shipped "
    "recipes, evaluation seeds (each draws its own true state and observation from the prior). The shipped S1 "
    "and SO(3) recipes train the map on the prior given a reading near the observation (`filter.localise`: the "
    "20% and 5% of simulated readings nearest it) and move draws of that localised prior; that prior alone is "
    "rejection ABC with the same tolerance, its column shows what the map adds. SIR weighs prior draws by the "
    "likelihood and resamples: with as many particles as OT moves, with as many prior draws as the OT map "
    "simulated (the equal-simulation budget) and with as many as fit in OT's training time (the equal-time "
    "budget, capped at 2 x 10^7 draws). The EnKF moves the same prior draws by one perturbed-observation "
    "Kalman update in the manifold's chart. The whole-prior cases (`--cases \"S1 static, whole prior\" "
    "\"SO(3) static, whole prior\"`), where run, are the paper's map on the same seeds.")


def run_one(case: str, seed: int, extra: list[str], root: Path) -> dict:
    slug = "".join(c if c.isalnum() else "_" for c in case).strip("_")
    run_dir = root / f"{slug}_s{seed}"
    cmd = [sys.executable, "-m", "otm", "filter", *CASES[case], f"seed={seed}", "eval.sir_budgets=true", "figures=false",
           *extra, f"hydra.run.dir={run_dir}"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        sys.stderr.write(proc.stderr[-2000:])
        return {"case": case, "seed": seed, "error": proc.returncode}
    m = json.loads((run_dir / "metrics.json").read_text())
    row = {"case": case, "seed": seed, "run_dir": str(run_dir), "ed_ot_ratio": m["ed_ot_ratio"],
           "ed_sir_ratio": m["ed_sir_ratio"], "mode_gap": _mode_gap(m),
           "ed_final_over_best": m.get("stability", {}).get("ed_final_over_best"),
           "train_wall_time_s": m["train_wall_time_s"], "mode_mass": m.get("mode_mass"),
           "ed_source_ratio": m.get("ed_source_ratio"), "kuiper_p_ot": m.get("kuiper_p_ot"),
           "kuiper_p_sir": m.get("kuiper_p_sir"), "compute": m.get("compute"), "ed_enkf_ratio": m.get("ed_enkf_ratio"),
           **{k: m.get(k) for k in ("ed_sir_equal_simulations_ratio", "ed_sir_equal_time_ratio",
                                    "sir_equal_simulations_particles", "sir_equal_time_particles",
                                    "sir_equal_time_capped", "sir_equal_time_wall_s")}}
    gap = "" if row["mode_gap"] is None else f"  mode-mass gap {row['mode_gap']:.3f}"
    print(f"  {case:<13} seed {seed}: ED/floor OT {row['ed_ot_ratio']:.2f} SIR {row['ed_sir_ratio']:.2f}{gap}"
          f"  final/best {row['ed_final_over_best'] or float('nan'):.2f}  ({row['train_wall_time_s']:.0f} s)",
          flush=True)
    return row


#: the table's columns of the rows that stand against the OT filter, and their names
RIVALS = {"ed_source_ratio": "its ABC prior (no map)", "ed_enkf_ratio": "the EnKF", "ed_sir_ratio": "SIR with as many particles",
          "ed_sir_equal_simulations_ratio": "SIR at its simulations", "ed_sir_equal_time_ratio": "SIR at its train time"}


def summary(table: dict) -> str:
    """"Where the OT filter is the right choice, and where it is not", from the rows: per case, the rows
    whose interval lies wholly above the OT filter's (OT ahead) and wholly below it (OT behind)."""
    out = ["## Where the OT filter is the right choice, and where it is not", "",
           "From the rows below (energy distance / floor, value [95% interval]; ahead only where the intervals "
           "do not overlap):", ""]
    for case, st in table.items():
        ot = st["ed_ot_ratio"]
        ahead = [n for k, n in RIVALS.items() if math.isfinite(st[k][0]) and st[k][1] > ot[2]]
        behind = [f"{n} ({st[k][0]:.2f} [{st[k][1]:.2f}, {st[k][2]:.2f}])" for k, n in RIVALS.items()
                  if math.isfinite(st[k][0]) and st[k][2] < ot[1]]
        out.append(f"- {case}: OT {ot[0]:.2f} [{ot[1]:.2f}, {ot[2]:.2f}]; ahead of "
                   f"{', '.join(ahead) or 'none of the others'}; behind {', '.join(behind) or 'none'}.")
    return "\n".join(out) + "\n\n## The table\n\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", type=int, nargs="+", default=None, help="for every case (default: per case)")
    ap.add_argument("--cases", nargs="+", default=[c for c in CASES if "whole prior" not in c], choices=list(CASES),
                    metavar="CASE", help="default: the shipped recipes (the whole-prior cases on request)")
    a, root, t0 = parse_script_args(ap, "filter", "outputs/filter-accuracy")
    seeds = {c: a.seeds or DEFAULT_SEEDS[c] for c in a.cases}
    jobs = [(c, s) for c in a.cases for s in seeds[c]]
    results = run_jobs(lambda c, s: run_one(c, s, a.overrides, root), jobs, a.jobs)
    header = ["case", "command", "OT", "ABC (OT's source, no map)", "EnKF (in the chart)", "SIR, same N",
              "SIR at OT's simulations",
              "SIR at OT's train time", "mode-mass gap OT vs exact", "OT train s", "OT simulations"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    table = {}
    for case in a.cases:
        ok = [r for r in results if r["case"] == case and "error" not in r]
        if not ok:
            lines.append(f"| {case} | failed |" + " |" * (len(header) - 2))
            continue

        def stat(key):
            vals = np.array([r[key] for r in ok if r.get(key) is not None], dtype=float)
            return interval(vals) if vals.size else (float("nan"),) * 3

        keys = ("ed_ot_ratio", "ed_source_ratio", "ed_enkf_ratio", "ed_sir_ratio", "ed_sir_equal_simulations_ratio",
                "ed_sir_equal_time_ratio", "mode_gap", "train_wall_time_s")
        st = {k: stat(k) for k in keys}
        table[case] = {k: list(v) for k, v in st.items()}
        cmd = "`otm filter " + " ".join(CASES[case] + a.overrides) + "`"
        n_time = int(np.median([r["sir_equal_time_particles"] for r in ok]))
        capped = " (capped)" if any(r.get("sir_equal_time_capped") for r in ok) else ""
        sims = int(np.median([r["compute"]["ot"]["simulations"] for r in ok]))
        source = "prior" if not np.isfinite(st["ed_source_ratio"][0]) else cell(st["ed_source_ratio"], 2)
        lines.append(f"| {case} | {cmd} | {cell(st['ed_ot_ratio'], 2)} | {source} | {cell(st['ed_enkf_ratio'], 2)} | "
                     f"{cell(st['ed_sir_ratio'], 2)} | "
                     f"{cell(st['ed_sir_equal_simulations_ratio'], 2)} (N = {sims:,}) | "
                     f"{cell(st['ed_sir_equal_time_ratio'], 2)} (N = {n_time:,}{capped}) | "
                     f"{cell(st['mode_gap'], 3)} | {st['train_wall_time_s'][0]:.0f} | {sims:,} |")
    md = (summary(table) + "\n".join(lines) + f"\n\nEnergy distance to the exact posterior over its noise floor (1: as close as a "
          f"second exact sample): the mean [95% bootstrap interval] over the evaluation seeds (no recipe was tuned on "
          f"them): {'; '.join(f'{c}: ' + ', '.join(map(str, v)) for c, v in seeds.items())}; runs in {shown_folder(root)}.\n")
    (root / "filter_accuracy.md").write_text(md)
    (root / "filter_accuracy.json").write_text(json.dumps({"table": table, "runs": results}, indent=1))
    print(md)
    if a.docs:
        write_docs_page(a.docs, DOCS_TITLE, DOCS_INTRO, md, "make filter-accuracy", time.perf_counter() - t0)


if __name__ == "__main__":
    main()
