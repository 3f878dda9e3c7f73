"""Tune one filter key on the protocol's tuning seeds: `otm filter` for every value and seed, pooled errors.

    python scripts/tune_filter.py --key filter.gate --values 0 1 1.5 2 3 --rank position \\
        --docs docs/tuning-se2-landmarks.md -- model=se2_landmarks 'filter.filters=[gaussian]' filter.simulations=20

Every (value, seed) is one run (kept in its folder: a rerun reuses finished ones). The table gives, per value
and error, the RMS over every simulation of every seed with its 95% bootstrap interval, and each seed's RMS;
the value with the lowest pooled ``--rank`` error is marked. Only tuning seeds are accepted: the evaluation
seeds are for the benchmark pages (scripts/protocol.py).
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
import time

from protocol import EVALUATION_SEEDS, FILTER_LABELS, TUNING_SEEDS, cell, cost_cell, interval, pool, run_filter
from seed_tables import parse_script_args, run_jobs, shown_folder, write_docs_page


def calibration_stats(runs: list[dict], setup: str, filt: str, errors: list[str]) -> list[str]:
    """The filter's calibration statistics in the runs' summaries (NEES, credible-set coverage): every
    summary key that is not an error's RMSE."""
    rmse = {f"{e}_rmse" for e in errors}
    return [k for k in runs[0]["setups"][setup]["summary"].get(filt, {}) if k not in rmse]


def tune_table(runs: dict, values: list[str], seeds: list[int], filt: str, errors: list[str], rank: str):
    """(markdown lines, payload, best value) from runs[(value, seed)] -> metrics."""
    done = [m for m in runs.values() if "error" not in m]
    setup = next(iter(done[0]["setups"])) if done else None
    calib = calibration_stats(done, setup, filt, errors) if done else []
    head = ["value", *[f"{e} RMSE, pooled" for e in errors], *[f"{c}, mean" for c in calib],
            f"{rank} RMSE per seed", "s / run"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    payload, scores = {}, {}
    for v in values:
        ok = [s for s in seeds if "error" not in runs[(v, s)]]
        ms = [runs[(v, s)] for s in ok]
        if not ms:
            lines.append(f"| {v} | failed |" + " |" * (len(head) - 2))
            continue
        stats = {e: interval(pool(ms, setup, filt, f"{e}_rmse"), rms=True) for e in errors}
        stats.update({c: interval(pool(ms, setup, filt, c)) for c in calib})
        per_seed = [math.sqrt(pool([m], setup, filt, f"{rank}_rmse").mean()) for m in ms]
        scores[v] = stats[rank][0]
        payload[v] = {"pooled": stats, "per_seed": dict(zip(ok, per_seed))}
        wall, _ = cost_cell(ms, setup, filt)
        lines.append(f"| {v} | " + " | ".join([cell(stats[e]) for e in errors] + [cell(stats[c], 2) for c in calib])
                     + " | "
                     + ", ".join(f"{p:.3g}" for p in per_seed) + f" | {wall} |")
    best = min(scores, key=scores.get) if scores else None
    lines = [ln.replace(f"| {best} |", f"| **{best}** |", 1) if best is not None and ln.startswith(f"| {best} |")
             else ln for ln in lines]
    return lines, payload, best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--key", required=True, help="the key to tune, e.g. filter.gate")
    ap.add_argument("--values", nargs="+", required=True)
    ap.add_argument("--rank", required=True, help="the error that picks the value (an error of the model)")
    ap.add_argument("--filter", default=None, help="the filter whose errors count (default: the first of "
                                                   "filter.filters)")
    ap.add_argument("--seeds", type=int, nargs="+", default=TUNING_SEEDS)
    a, root, t0 = parse_script_args(ap, "filter", "outputs/tuning")
    extra, started = a.overrides, time.time()
    if not set(a.seeds) <= set(TUNING_SEEDS):
        ap.error(f"--seeds {a.seeds}: only tuning seeds {TUNING_SEEDS[0]}-{TUNING_SEEDS[-1]} may tune a setting "
                 f"(the evaluation seeds {EVALUATION_SEEDS[0]}-{EVALUATION_SEEDS[-1]} are reported, never tuned on)")

    def one(value: str, seed: int) -> dict:
        return run_filter([*extra, f"seed={seed}", f"{a.key}={value}"], root / f"{a.key}-{value}" / f"seed{seed}")

    jobs = [(v, s) for v in a.values for s in a.seeds]
    runs = dict(zip(jobs, run_jobs(one, jobs, a.jobs)))
    done = next((m for m in runs.values() if "error" not in m), None)
    if done is None:
        sys.exit(f"every run failed; the first: {next(iter(runs.values()))}")
    setup = next(iter(done["setups"]))
    filt = a.filter or done["filters"][0]
    errors = done["setups"][setup]["errors"]
    if a.rank not in errors:
        ap.error(f"--rank {a.rank}: the model's errors are {errors}")
    lines, payload, best = tune_table(runs, a.values, a.seeds, filt, errors, a.rank)
    seeds = f" --seeds {' '.join(map(str, a.seeds))}" if a.seeds != TUNING_SEEDS else ""
    cmd = (f"python scripts/tune_filter.py --key {a.key} --values {' '.join(a.values)} --rank {a.rank}{seeds} -- "
           + shlex.join(extra))
    files = [root / f"{a.key}-{v}" / f"seed{s}" / "metrics.json" for v, s in jobs]
    reused = sum(f.is_file() and f.stat().st_mtime < started for f in files)
    md = "\n".join([f"`{a.key}` picked by the lowest pooled {a.rank} RMSE of {FILTER_LABELS.get(filt, filt)}: "
                    f"**{best}**.", "", *lines, "",
                    f"Every cell: the RMS over the simulations of tuning seeds {a.seeds} [95% bootstrap interval], "
                    f"or each seed's RMS in seed order; runs in {shown_folder(root)}"
                    + (f"; {reused} of its {len(jobs)} runs were finished by earlier invocations and reused"
                       if reused else "") + ".", ""])
    (root / "tuning.json").write_text(json.dumps({"key": a.key, "best": best, "values": payload, "overrides": extra},
                                                 indent=1))
    print(md)
    if a.docs:
        intro = (f"`{shlex.join(extra)}` with `{a.key}` set to each of {', '.join(a.values)}, on the tuning seeds "
                 f"(no benchmark page reports them).")
        write_docs_page(a.docs, f"Tuning {a.key}", intro, md, cmd, time.perf_counter() - t0)


if __name__ == "__main__":
    main()
