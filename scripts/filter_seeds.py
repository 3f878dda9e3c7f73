"""The S1 dynamic example over seeds: `make filter-seeds` (ARGS="--seeds 0 1 -- key=value").

Runs `otm filter model=s1_dynamic seed=<s>` for each seed (10 simulations each, both setups: the
filters told the true velocity, and told u = 0), two at a time with one torch thread each, and
writes outputs/filter-seeds/<timestamp>/filter_seeds.md and .json: per seed the time-averaged MSE
of the estimate of d(theta, 0) for OT, EnKF and SIR and the ratio OT / SIR, then the median and
the maximum of the ratio against the bars (median <= 1.10, max <= 1.30).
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

BARS = {"median": 1.10, "max": 1.30}
DOCS_TITLE = "The S1 dynamic filter over seeds"
DOCS_INTRO = ("The paper's dynamic S1 example (uniform prior, range sensor, 20 steps, 1000 particles, 10 "
              "simulations per seed) with shipped defaults: the time-averaged MSE of each filter's estimate "
              "of d(theta, 0) and the ratio OT / SIR, per seed and setup (known: the filters are told the "
              "true velocity; unknown: they assume u = 0).")


def run_one(seed: int, extra: list[str], root: Path) -> dict:
    run_dir = root / f"seed_{seed}"
    cmd = [sys.executable, "-m", "otm", "filter", "model=s1_dynamic", f"seed={seed}", "threads=1", *extra,
           f"hydra.run.dir={run_dir}"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        sys.stderr.write(proc.stderr[-2000:])
        return {"seed": seed, "error": proc.returncode}
    m = json.loads((run_dir / "metrics.json").read_text())
    row = {"seed": seed, "run_dir": str(run_dir), "wall_time_s": m["wall_time_s"],
           "setups": {k: {"mse": v["mse_time_avg"], "ot_over_sir": v["ot_over_sir"]} for k, v in m["setups"].items()}}
    print(f"  seed {seed}: " + ", ".join(f"{k} OT/SIR {v['ot_over_sir']:.3f}" for k, v in row["setups"].items())
          + f"  ({row['wall_time_s']:.0f} s)", flush=True)
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", type=int, nargs="+", default=list(range(10)))
    a, root, t0 = parse_script_args(ap, "filter", "outputs/filter-seeds")
    rows = [r for r in run_jobs(lambda _, s: run_one(s, a.overrides, root), [("", s) for s in a.seeds], a.jobs)]
    ok = [r for r in rows if "error" not in r]
    setups = list(ok[0]["setups"]) if ok else []
    lines = ["| seed | " + " | ".join(f"{s}: OT / EnKF / SIR MSE | {s}: OT / SIR" for s in setups) + " |",
             "|---|" + "---|---|" * len(setups)]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['seed']} | failed (exit {r['error']}) |")
            continue
        cells = []
        for s in setups:
            v = r["setups"][s]
            cells.append(f"{v['mse']['ot']:.4f} / {v['mse']['enkf']:.4f} / {v['mse']['sir']:.4f} | "
                         f"{v['ot_over_sir']:.3f}")
        lines.append(f"| {r['seed']} | " + " | ".join(cells) + " |")
    summary = {}
    for s in setups:
        ratios = [r["setups"][s]["ot_over_sir"] for r in ok]
        summary[s] = {"median": statistics.median(ratios), "max": max(ratios), "min": min(ratios)}
    lines.append("")
    for s, v in summary.items():
        verdict = "meets" if v["median"] <= BARS["median"] and v["max"] <= BARS["max"] else "misses"
        lines.append(f"- **{s}**: OT / SIR median {v['median']:.3f}, max {v['max']:.3f}, min {v['min']:.3f} "
                     f"({verdict} the bars median <= {BARS['median']}, max <= {BARS['max']})")
    cmd = "otm filter model=s1_dynamic seed=<s> " + " ".join(a.overrides)
    md = "\n".join(lines) + f"\n\nSeeds {a.seeds}; each row `{cmd.strip()}`; runs in {root}.\n"
    (root / "filter_seeds.md").write_text(md)
    (root / "filter_seeds.json").write_text(json.dumps({"summary": summary, "runs": rows}, indent=2))
    print(md)
    if a.docs:
        write_docs_page(a.docs, DOCS_TITLE, DOCS_INTRO, md, "make filter-seeds", time.perf_counter() - t0)


if __name__ == "__main__":
    main()
