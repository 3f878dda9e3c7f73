"""The SE(2) robot-localization benchmark of UKF-M: `make localization` (ARGS="--particles 100 -- key=value").

Runs `otm filter model=se2_localization filter.particles=<N>` for each N (default 100 and 1000): the
OT filter, SIR, the EnKF and the invariant EKF on the same 100 Monte-Carlo runs (the IEKF does not
depend on N), and writes outputs/localization/<timestamp>/localization.md and .json: the heading and
position RMSE over all 4000 ticks and all runs, each filter's time, and the comparisons the issue
sets (OT with N = 1000 within 5% of the IEKF on both; with N = 100 better than SIR with N = 100 on
both and within 15% of the IEKF).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

from seed_tables import parse_script_args, write_docs_page

DOCS_TITLE = "SE(2) localization: the UKF-M benchmark"
DOCS_INTRO = ("Barrau & Bonnabel (2017), Sec. IV, as UKF-M's `benchmarks/localization.py` sets it up: a 40 s "
              "circle of radius 5 m, odometry at 100 Hz (noise 0.01 m/s, 1 deg/s), GPS at 1 Hz (std 1 m), "
              "initial heading error ~ N(0, (45 deg)^2) given to the filters as their prior. RMSE over all "
              "4000 ticks and all runs; every filter on the same runs. Published over 100 other runs: IEKF "
              "11.35 deg / 0.45 m; the Monte-Carlo spread is about +-1 deg, so compare filters within a row "
              "block, not with the published numbers alone.")


def run_one(n: int, extra: list[str], root: Path) -> dict:
    run_dir = root / f"particles_{n}"
    cmd = [sys.executable, "-m", "otm", "filter", "model=se2_localization", f"filter.particles={n}", *extra,
           f"hydra.run.dir={run_dir}"]
    metrics = run_dir / "metrics.json"
    if metrics.is_file() and json.loads(metrics.read_text()).get("status") == "finished":
        m = json.loads(metrics.read_text())           # --out of an earlier call: its finished runs stay
        wall = m["wall_time_s"]
    else:
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            sys.stderr.write(proc.stderr[-3000:])
            return {"particles": n, "error": proc.returncode}
        m = json.loads(metrics.read_text())
    (setup,) = m["setups"].values()
    row = {"particles": n, "run_dir": str(run_dir), "wall_s": wall, "rmse": setup["rmse"],
           "filter_s": m.get("filter_time_s", {}), "simulations": m["simulations"]}
    print(f"  N = {n}: " + "; ".join(f"{k} {v['heading']:.2f} deg {v['position']:.3f} m"
                                   for k, v in row["rmse"].items()) + f"  ({wall:.0f} s)", flush=True)
    return row


def verdicts(rows: list[dict]) -> list[str]:
    """The issue's comparisons, each with the numbers it compares."""
    by_n = {r["particles"]: r["rmse"] for r in rows if "error" not in r}
    out = []
    for n, r in sorted(by_n.items()):
        if "ot" not in r or "iekf" not in r:
            continue
        rel = {e: r["ot"][e] / r["iekf"][e] - 1.0 for e in ("heading", "position")}
        bar = 0.05 if n >= 1000 else 0.15
        ok = all(v <= bar for v in rel.values())
        line = (f"- N = {n}: OT vs IEKF {rel['heading']:+.1%} heading, {rel['position']:+.1%} position "
                f"({'within' if ok else 'not within'} {bar:.0%})")
        if "sir" in r and n < 1000:
            better = all(r["ot"][e] < r["sir"][e] for e in ("heading", "position"))
            line += (f"; OT {'better' if better else 'not better'} than SIR on both "
                     f"({r['ot']['heading']:.2f} vs {r['sir']['heading']:.2f} deg, "
                     f"{r['ot']['position']:.3f} vs {r['sir']['position']:.3f} m)")
        out.append(line)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--particles", type=int, nargs="+", default=[100, 1000])
    # --out of an earlier call: its finished runs are read, not rerun
    a, root, t0 = parse_script_args(ap, "filter", "outputs/localization", jobs=False)
    rows = [run_one(n, a.overrides, root) for n in a.particles]
    lines = ["| particles N | filter | heading RMSE (deg) | position RMSE (m) | filter time (s) | run wall (s) |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['particles']} | failed (exit {r['error']}) | | | | |")
            continue
        for k, v in r["rmse"].items():
            t = r["filter_s"].get(k)
            lines.append(f"| {r['particles']} | {k} | {v['heading']:.2f} | {v['position']:.3f} | "
                         f"{'' if t is None else f'{t:.0f}'} | {r['wall_s']:.0f} |")
    cmd = "otm filter model=se2_localization filter.particles=<N> " + " ".join(a.overrides)
    md = "\n".join(lines + [""] + verdicts(rows)) + f"\n\nEach block `{cmd.strip()}`; runs in {root}.\n"
    (root / "localization.md").write_text(md)
    (root / "localization.json").write_text(json.dumps({"runs": rows}, indent=2))
    print(md)
    if a.docs:
        write_docs_page(a.docs, DOCS_TITLE, DOCS_INTRO, md, "make localization", time.perf_counter() - t0)


if __name__ == "__main__":
    main()
