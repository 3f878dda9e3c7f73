"""Accuracy of the static filtering examples: `make filter-accuracy` (ARGS="--seeds 0 1 -- key=value").

Runs `otm filter model=<case> seed=<s>` for each case and seed (each seed draws its own true state
and observation from the prior), in parallel with one torch thread each, and writes
outputs/filter-accuracy/<timestamp>/filter_accuracy.md and .json: the median (min-max) over seeds
of the OT and SIR posterior energy distance to the exact posterior over its noise floor, the
largest gap between the OT and exact mode masses, the final-over-best ratio of the monitored
energy distance (training stability), and the wall time.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

from seed_tables import cell, parse_script_args, run_jobs, tabulate, write_docs_page, write_table

CASES = {"S1 static": ["model=s1_static", "model.y=null"],
         "SE(2) static": ["model=se2_static", "model.y=null"],
         "SO(3) static": ["model=so3_static"],
         # the paper's map, trained on the whole prior, on the same seeds (the shipped S1 and SO(3)
         # recipes localise the prior: filter.localise)
         "S1 static, whole prior": ["model=s1_static", "model.y=null", "filter.localise=1"],
         "SO(3) static, whole prior": ["model=so3_static", "filter.localise=1"]}
#: the issue's protocol: 5 observations drawn from the prior on S1; 3 seeds elsewhere
DEFAULT_SEEDS = {"S1 static": [0, 1, 2, 3, 4], "SE(2) static": [0, 1, 2], "SO(3) static": [0, 1, 2],
                 "S1 static, whole prior": [0, 1, 2, 3, 4], "SO(3) static, whole prior": [0, 1, 2]}


def _mode_gap(m: dict) -> float | None:
    mm = m.get("mode_mass")
    if not mm:
        return None
    return max(abs(a - b) for a, b in zip(mm["ot"], mm["exact"]))


#: the page `--docs` writes
DOCS_TITLE = 'Filtering accuracy: the static examples'
DOCS_INTRO = (
    "Energy distance of each filter's particles to exact posterior draws over its noise floor, the "
    'largest gap between the OT and the exact mode masses, and the final over the best monitored '
    'energy distance (training stability); median (min-max) over seeds, shipped defaults. S1 static '
    'draws its true heading per seed (five observations). The shipped S1 and SO(3) recipes train the '
    'map on the prior given a reading near the observation (`filter.localise`: the 20% and 5% of '
    'simulated readings nearest it) and move draws of that localised prior; its own energy distance '
    'is the source column, so what the map adds is visible. The whole-prior rows are the paper\'s map '
    'on the same seeds. Kuiper p: the circular two-sample test of the particles against 20 N exact '
    'draws (S1 only). ')


def run_one(case: str, seed: int, extra: list[str], root: Path) -> dict:
    slug = "".join(c if c.isalnum() else "_" for c in case).strip("_")
    run_dir = root / f"{slug}_s{seed}"
    cmd = [sys.executable, "-m", "otm", "filter", *CASES[case], f"seed={seed}", *extra, f"hydra.run.dir={run_dir}"]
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
           "kuiper_p_sir": m.get("kuiper_p_sir")}
    gap = "" if row["mode_gap"] is None else f"  mode-mass gap {row['mode_gap']:.3f}"
    print(f"  {case:<13} seed {seed}: ED/floor OT {row['ed_ot_ratio']:.2f} SIR {row['ed_sir_ratio']:.2f}{gap}"
          f"  final/best {row['ed_final_over_best'] or float('nan'):.2f}  ({row['train_wall_time_s']:.0f} s)",
          flush=True)
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", type=int, nargs="+", default=None, help="for every case (default: per case)")
    ap.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES), metavar="CASE")
    a, root, t0 = parse_script_args(ap, "filter", "outputs/filter-accuracy")
    seeds = {c: a.seeds or DEFAULT_SEEDS[c] for c in a.cases}
    jobs = [(c, s) for c in a.cases for s in seeds[c]]
    results = run_jobs(lambda c, s: run_one(c, s, a.overrides, root), jobs, a.jobs)
    keys = ["ed_ot_ratio", "ed_sir_ratio", "ed_source_ratio", "mode_gap", "kuiper_p_ot", "kuiper_p_sir",
            "ed_final_over_best", "train_wall_time_s"]
    header = ["case", "command", "OT ED / floor", "SIR ED / floor", "the map's source ED / floor",
              "max mode-mass gap OT vs exact", "Kuiper p: OT / SIR", "final / best ED", "train time (s)"]

    def row(case: str, st: dict) -> str:
        cmd = "`otm filter " + " ".join(CASES[case] + a.overrides) + "`"
        source = "prior" if st["ed_source_ratio"] is None else cell(st["ed_source_ratio"])
        kuiper = "–" if st["kuiper_p_ot"] is None else f"{cell(st['kuiper_p_ot'], 3)} / {cell(st['kuiper_p_sir'], 3)}"
        return (f"| {case} | {cmd} | {cell(st['ed_ot_ratio'])} | {cell(st['ed_sir_ratio'])} | {source} | "
                f"{cell(st['mode_gap'], 3)} | {kuiper} | {cell(st['ed_final_over_best'])} | "
                f"{st['train_wall_time_s'][0]:.0f} |")

    rows, table = tabulate(a.cases, results, keys, len(header), row)
    md = write_table(root, "filter_accuracy", header, rows, seeds, {"table": table, "runs": results})
    print(md)
    if a.docs:
        write_docs_page(a.docs, DOCS_TITLE, DOCS_INTRO, md, "make filter-accuracy", time.perf_counter() - t0)


if __name__ == "__main__":
    main()
