"""Accuracy table for the paper's four transport cases: `make accuracy` (ARGS="--seeds 0 1 2 -- key=value").

Runs `otm train` for each case and seed (in parallel, one torch thread each), then writes
outputs/accuracy/<timestamp>/accuracy.md and accuracy.json with the median over seeds of the
energy-distance / noise-floor ratios, the cost / exact-cost ratios and the wall times.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

from seed_tables import cell, parse_script_args, run_jobs, tabulate, write_docs_page, write_table

CASES = {
    "S1 Gaussians (1)": ["manifold=s1"],
    "S1 mixture (2)": ["manifold=s1", "distribution=s1_mixture"],
    "SE(2)": ["manifold=se2"],
    "SO(3)": ["manifold=so3"],
    "S1 split (development)": ["manifold=s1", "distribution=s1_far"],
    "SO(3) split (development)": ["manifold=so3", "distribution=so3_far"],
    # split cases of the same kind that no recipe was tuned on (the first table, SO(3) about
    # another axis)
    "S1 split (check)": ["manifold=s1", "distribution=s1_far", "distribution.source.scale=0.2",
                         "distribution.target.mean=3.0", "distribution.target.scale=0.5"],
    "SE(2) split (check)": ["manifold=se2", "distribution.target.mean=[1.0,0.5,3.0]"],
    "SO(3) split (check)": ["manifold=so3", "distribution=so3_far", "distribution.source.scale=0.2",
                            "distribution.target.mean=[1.6743,1.6743,1.6743]", "distribution.target.scale=0.2"],
}
KEYS = ["ed_forward_ratio", "ed_backward_ratio", "cost_forward_ratio", "cost_backward_ratio",
        "map_rms_forward", "map_rms_backward", "uvp_forward", "uvp_backward", "train_wall_time_s",
        "low_density_share_forward", "low_density_share_target"]
#: the paper's map T = exp(-grad phi) on the same runs (metrics.json's *_gradient keys, or the chosen map
#: itself where it is the gradient one)
GRADIENT = ["ed_forward_ratio", "cost_forward_ratio", "map_rms_forward", "low_density_share_forward"]


#: the page `--docs` writes
DOCS_TITLE = "Transport accuracy: the paper's four cases and five split cases"
DOCS_INTRO = (
    "Energy distance of the pushed samples to fresh target samples over its noise floor (1: as good "
    "as a second sample of the target), transport cost over the exact OT cost, and on S1 the RMS "
    "error of the maps against the exact ones; median (min-max) over seeds, shipped defaults. "
    "The forward map is the default, the learned map T = exp(-grad phi) (on S1 phi has the entropic "
    "c-transform part, otm/transport/entropic.py); with `-- map.forward=auto` (or another estimator) a "
    "second table puts the paper's map next to the chosen one on the same runs. L2-UVP: 100 E d(T(x), "
    "T*(x))^2 / Var(Q) against the exact optimal map, on S1 where P and Q are wrapped Gaussians (the "
    "backward map's against T*^-1, over Var(P)); the estimators against known optimal maps on every "
    "manifold are in docs/map-benchmark.md. "
    "Low density: the share of the pushed mass where a KDE of the target is below 1% of its "
    "maximum, and that share for target samples. The two development split cases are those of the "
    "transport-accuracy issue (conf/distribution/s1_far.yaml, so3_far.yaml); the three check cases are "
    "split cases of the same kind that nothing was tuned on (S1 N(0, 0.2^2) -> N(3.0, 0.5^2); SE(2) "
    "with the target heading turned to 3.0 rad; SO(3) from I to a 2.9 rad rotation about (1, 1, 1), "
    "scale 0.2).")


def run_one(case: str, seed: int, extra: list[str], root: Path) -> dict:
    slug = "".join(c if c.isalnum() else "_" for c in case).strip("_")
    run_dir = root / f"{slug}_s{seed}"
    cmd = [sys.executable, "-m", "otm", "train", *CASES[case], f"seed={seed}", "figures=false", *extra,
           f"hydra.run.dir={run_dir}"]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        sys.stderr.write(proc.stderr[-2000:])
        return {"case": case, "seed": seed, "error": proc.returncode}
    m = json.loads((run_dir / "metrics.json").read_text())
    m.update(case=case, seed=seed, wall_s=time.perf_counter() - t0, run_dir=str(run_dir))
    print(f"  {case:<18} seed {seed}: ED/floor fwd {m['ed_forward_ratio']:.2f} bwd {m['ed_backward_ratio']:.2f}"
          f"  cost/exact fwd {m['cost_forward_ratio']:.3f} bwd {m['cost_backward_ratio']:.3f}"
          f"  ({m['wall_s']:.0f} s)", flush=True)
    return m


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES), metavar="CASE")
    a, root, t0 = parse_script_args(ap, "train", "outputs/accuracy")
    jobs = [(c, s) for c in a.cases for s in a.seeds]
    results = run_jobs(lambda c, s: run_one(c, s, a.overrides, root), jobs, a.jobs)
    header = ["case", "command", "ED fwd / floor", "ED bwd / floor", "cost fwd / exact", "cost bwd / exact",
              "map RMS fwd / bwd (rad)", "L2-UVP fwd / bwd (%)", "train time (s)"]

    def row(case: str, st: dict) -> str:
        cmd = "`otm train " + " ".join(CASES[case] + a.overrides) + "`"
        rms = "–" if st["map_rms_forward"] is None else f"{st['map_rms_forward'][0]:.3f} / {st['map_rms_backward'][0]:.3f}"
        uvp = "–" if st["uvp_forward"] is None else f"{cell(st['uvp_forward'], 3)} / {cell(st['uvp_backward'], 3)}"
        return (f"| {case} | {cmd} | {cell(st['ed_forward_ratio'])} | {cell(st['ed_backward_ratio'])} | "
                f"{cell(st['cost_forward_ratio'], 3)} | {cell(st['cost_backward_ratio'], 3)} | {rms} | {uvp} | "
                f"{st['train_wall_time_s'][0]:.0f} |")

    for r in results:
        if "error" not in r:
            r["chosen"] = r.get("forward_map", "gradient")
            for k in GRADIENT:
                r[f"{k}_gradient"] = r.get(f"{k}_gradient", r.get(k))
    rows, table = tabulate(a.cases, results, KEYS + [f"{k}_gradient" for k in GRADIENT], len(header), row)
    if all(r.get("chosen") == "gradient" for r in results if "error" not in r):
        cases = []   # the learned map is the reported one everywhere: no second table
    else:
        cases = a.cases
    rows += [] if not cases else ["", "| case | forward map chosen (per seed) | ED fwd / floor: chosen / paper's | "
             "cost fwd / exact: chosen / paper's | map RMS fwd: chosen / paper's | "
             "low density: chosen / paper's / target |", "|---|---|---|---|---|---|"]
    for case in cases:
        st = table.get(case, {}).get("median_min_max")
        if st is None:
            continue
        chosen = ", ".join(r["chosen"] for r in results if r["case"] == case and "error" not in r)

        def pair(key, digits=2):
            return f"{cell(st[key], digits)} / {cell(st[key + '_gradient'], digits)}"

        rms = "–" if st["map_rms_forward"] is None else pair("map_rms_forward", 3)
        rows.append(f"| {case} | {chosen} | {pair('ed_forward_ratio')} | {pair('cost_forward_ratio', 3)} | {rms} | "
                    f"{pair('low_density_share_forward', 4)} / {cell(st['low_density_share_target'], 4)} |")
    md = write_table(root, "accuracy", header, rows, a.seeds, {"table": table, "runs": results})
    print(md)
    if a.docs:
        write_docs_page(a.docs, DOCS_TITLE, DOCS_INTRO, md, "make accuracy", time.perf_counter() - t0)


if __name__ == "__main__":
    main()
