"""`make bench`: otm's training loop against a plain eager loop, in the same process, and how cost grows.

Prints a table per section and writes outputs/bench/<timestamp>/bench.json and scaling.png:

1. single run, outer iterations per second (10 U-steps each) on S1, SE(2), SO(3) at the paper's
   sizes (batch 64, width 32, 2 residual blocks): otm's trainer and the eager reference
   (benchmarks/reference.py), alternating, several repeats, median and range, and their ratio;
2. K = 10 runs stacked in one trainer against K sequential reference runs (per-run throughput);
3. the final objective of otm and of the reference on the same problem and seeds;
4. end to end: `otm train` per manifold with its defaults, and `otm filter model=s1_dynamic`
   (10 simulations, OT next to SIR and EnKF, each filter's time from its metrics.json);
5. scaling: time per outer iteration and peak memory against batch size, number of training
   samples and dimension (torus T^d), and the memory of the energy distance up to n = 10^5.

The reference runs with torch's default thread count, as a plain script would; otm with its
configured ``threads: 1`` (tiny matrices do not pay for a thread pool) and its steps compiled, as
``compile: auto`` runs them from 2000 iterations. Section 1 also times the reference at one thread
and otm eager (``compile=false``), so those levers are visible on their own, and the first step's
seconds (the compile, or its load from inductor's cache).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from datetime import datetime
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from benchmarks import reference  # noqa: E402
from otm.manifolds import build_manifold  # noqa: E402
from otm.networks import Potential, VectorField  # noqa: E402
from otm.settings import OptimizerSettings
from otm.transport.trainer import TrainData, Trainer  # noqa: E402

PAPER = dict(batch_size=64, phi_batch_size=64, inner_steps=10, lr=1e-3, lr_final=1e-3, schedule="constant")
MANIFOLDS = ("s1", "se2", "so3")
DEFAULT_THREADS = torch.get_num_threads()
#: otm's trainers compile their steps (what `compile: auto` does for runs of 2000+ iterations);
#: --quick turns it off, the wiring check should not wait for the compiler
COMPILE = True


def say(msg: str = "") -> None:
    print(msg, flush=True)


# ---- timing helpers ----------------------------------------------------------------------

def otm_trainer(m, runs: int = 1, batch: int = 64, seed: int = 0, width: int = 32,
                compile: bool | None = None) -> Trainer:
    compile = COMPILE if compile is None else compile
    torch.manual_seed(seed)
    kw = dict(width=width, blocks=2, input_gain=5.0, runs=runs)
    s = OptimizerSettings(iterations=10 ** 9, **{**PAPER, "batch_size": batch, "phi_batch_size": batch})
    return Trainer(m, Potential(m, **kw), VectorField(m, **kw), s, seed=seed, compile=compile)


def first_step(tr: Trainer, data: TrainData) -> float:
    """Seconds of the first outer iteration (with compile: the compilation)."""
    torch.set_num_threads(1)
    t = time.perf_counter()
    tr.step(data)
    return time.perf_counter() - t


def data_for(m, n: int, runs: int = 1, seed: int = 0) -> TrainData:
    g = torch.Generator().manual_seed(seed)
    p = torch.stack([m.random_uniform(n, g) for _ in range(runs)])
    q = torch.stack([m.random_uniform(n, g) for _ in range(runs)])
    return TrainData(p=p, q=q)


def time_otm(tr: Trainer, data: TrainData, iters: int) -> float:
    """Seconds per outer iteration of otm's trainer (after a short warm-up)."""
    torch.set_num_threads(1)
    for _ in range(3):
        tr.step(data)
    t = time.perf_counter()
    for _ in range(iters):
        tr.step(data)
    return (time.perf_counter() - t) / iters


def time_reference(m, p, q, iters: int, threads: int = DEFAULT_THREADS) -> float:
    torch.set_num_threads(threads)
    reference.train(m, p, q, 3, input_gain=5.0)
    t = time.perf_counter()
    reference.train(m, p, q, iters, input_gain=5.0)
    return (time.perf_counter() - t) / iters


def spread(values: list[float]) -> dict:
    return {"median": statistics.median(values), "min": min(values), "max": max(values), "all": values}


# ---- sections ----------------------------------------------------------------------------

def single_and_stacked(args) -> dict:
    out = {}
    say("\n1-2. Throughput, outer iterations/s (10 U-steps each; batch 64, width 32, 2 blocks), "
        f"median [min-max] of {args.repeats}")
    say("otm: compiled steps (compile: auto turns them on from 2000 iterations); otm eager: compile=false"
        if COMPILE else "otm: eager steps (--quick: no compile)")
    say(f"{'manifold':9} {'reference':>22} {'ref 1 thread':>22} {'otm eager':>22} {'otm':>22} {'otm/ref':>8} "
        f"{'otm K=10 per run':>22} {'K=10/ref':>9} {'compile s':>10}")
    for name in MANIFOLDS:
        m = build_manifold(name)
        d1 = data_for(m, 10_000)
        dk = data_for(m, 10_000, runs=10)
        p, q = d1.p[0], d1.q[0]
        ref, ref1, eager, fast, stacked = [], [], [], [], []
        tr0, tr1, trk = otm_trainer(m, compile=False), otm_trainer(m), otm_trainer(m, runs=10)
        compile_s = {"single": first_step(tr1, d1), "k10": first_step(trk, dk)}
        for _ in range(args.repeats):  # alternate, so drifts in machine load hit all alike
            ref.append(1.0 / time_reference(m, p, q, args.iters))
            fast.append(1.0 / time_otm(tr1, d1, args.iters))
            ref1.append(1.0 / time_reference(m, p, q, args.iters, threads=1))
            stacked.append(10.0 / time_otm(trk, dk, max(args.iters // 2, 5)))
            eager.append(1.0 / time_otm(tr0, d1, args.iters))
        r = {k: spread(v) for k, v in {"reference": ref, "reference_1_thread": ref1, "otm_eager": eager,
                                       "otm": fast, "otm_k10_per_run": stacked}.items()}
        r["ratio_single"] = r["otm"]["median"] / r["reference"]["median"]
        r["ratio_eager"] = r["otm_eager"]["median"] / r["reference"]["median"]
        r["ratio_k10"] = r["otm_k10_per_run"]["median"] / r["reference"]["median"]
        r["compiled"] = tr1.compiled and trk.compiled
        r["first_step_s"] = compile_s
        out[name] = r

        def cell(k):
            v = r[k]
            return f"{v['median']:7.1f} [{v['min']:6.1f}-{v['max']:6.1f}]"
        say(f"{name:9} {cell('reference'):>22} {cell('reference_1_thread'):>22} {cell('otm_eager'):>22} "
            f"{cell('otm'):>22} {r['ratio_single']:7.2f}x {cell('otm_k10_per_run'):>22} {r['ratio_k10']:8.2f}x "
            f"{compile_s['single']:4.0f}/{compile_s['k10']:<4.0f}")
    say("compile s: the first outer iteration, 1 run / K = 10 (compilation, or a load from inductor's cache)")
    return out


def final_objective(args) -> dict:
    """otm and the reference on the paper's S1 case (1), same seeds: the objective they end at."""
    from omegaconf import OmegaConf

    from otm.distributions import build_distribution

    m = build_manifold("s1")
    spec = OmegaConf.to_container(OmegaConf.load(ROOT / "otm" / "conf" / "distribution" / "s1.yaml"))
    src = build_distribution(m, spec["source"], "source")
    tgt = build_distribution(m, spec["target"], "target")
    res = {"problem": "S1 case (1): Gaussians at 0 and pi, 10^4 samples, the paper's recipe",
           "iterations": args.objective_iters, "otm": [], "reference": []}
    say(f"\n3. Final objective J on {res['problem']} (mean over the last 10% of {args.objective_iters} "
        f"iterations), same seeds")
    tail = max(args.objective_iters // 10, 1)
    for seed in range(2):
        g = torch.Generator().manual_seed(100 + seed)
        p, q = src.sample(10_000, g), tgt.sample(10_000, g)
        torch.set_num_threads(DEFAULT_THREADS)
        _, _, hist = reference.train(m, p, q, args.objective_iters, input_gain=5.0, seed=seed)
        res["reference"].append(statistics.fmean(hist[-tail:]))
        torch.set_num_threads(1)
        tr = otm_trainer(m, seed=seed)
        tr.s.iterations, tr.s.log_every = args.objective_iters, 1
        tr.fit(TrainData(p=p, q=q), progress=False)
        res["otm"].append(statistics.fmean(tr.history.objective[-tail:]))
        say(f"  seed {seed}: otm J = {res['otm'][-1]:.4f}   reference J = {res['reference'][-1]:.4f}")
    res["seed_spread"] = max(abs(res["otm"][0] - res["otm"][1]), abs(res["reference"][0] - res["reference"][1]))
    res["otm_minus_reference"] = statistics.fmean(res["otm"]) - statistics.fmean(res["reference"])
    say(f"  otm - reference (mean over seeds) {res['otm_minus_reference']:+.4f}; "
        f"seed-to-seed difference up to {res['seed_spread']:.4f}")
    return res


def end_to_end(args, out_dir: Path) -> dict:
    """Each command's wall time, two commands at a time (each runs one torch thread, as configured)."""
    from concurrent.futures import ThreadPoolExecutor

    say("\n4. End to end (wall time of each command in a subprocess, two at a time)")
    jobs = [(f"otm train manifold={n} distribution={n}", ["train", f"manifold={n}", f"distribution={n}"])
            for n in ("so3", "se2", "s1")]
    jobs.insert(1, ("otm filter model=s1_dynamic", ["filter", "model=s1_dynamic"]))

    def run(job):
        label, cmd = job
        run_dir = out_dir / "runs" / "_".join(c.replace("=", "-") for c in cmd)
        t = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "otm", *cmd, f"hydra.run.dir={run_dir}"],
                              cwd=ROOT, capture_output=True, text=True)
        entry = {"command": " ".join(["otm", *cmd]), "wall_s": time.perf_counter() - t,
                 "returncode": proc.returncode}
        metrics = run_dir / "metrics.json"
        if metrics.is_file():
            mj = json.loads(metrics.read_text())
            for key in ("filter_time_s", "train_wall_time_s"):
                if key in mj:
                    entry[key] = mj[key]
        if proc.returncode:
            entry["error"] = proc.stderr.strip().splitlines()[-1:]
        return label, entry

    with ThreadPoolExecutor(max_workers=2) as pool:
        res = dict(pool.map(run, jobs))
    for label, _ in sorted(jobs):
        entry = res[label]
        line = f"  {entry['command']:45} {entry['wall_s']:7.1f} s"
        if "train_wall_time_s" in entry:
            line += f"   (training {entry['train_wall_time_s']:.1f} s)"
        if "filter_time_s" in entry:
            line += "   (analysis steps, 2 setups x 10 simulations: " + ", ".join(
                f"{k} {v:.1f} s" for k, v in entry["filter_time_s"].items()) + ")"
        if entry["returncode"]:
            line += f"   FAILED ({entry['returncode']}): {entry.get('error')}"
        say(line)
    return res


SCALING_CHILD = r"""
import json, resource, sys, time, torch
sys.path.insert(0, {root!r})
from benchmarks import bench
from benchmarks.bench import otm_trainer, data_for, time_otm
from otm.manifolds import build_manifold
bench.COMPILE = {compile!r}
rows = []
for kind, value in {points!r}:
    m = build_manifold("torus", dim=value) if kind == "dim" else build_manifold("s1")
    batch = value if kind == "batch" else 64
    n = value if kind == "n_train" else 10000
    tr, d = otm_trainer(m, batch=batch), data_for(m, n)
    sec = time_otm(tr, d, {iters})
    rows.append(dict(kind=kind, value=value, s_per_iter=sec,
                     peak_rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024))
print(json.dumps(rows))
"""

METRIC_CHILD = r"""
import json, resource, sys, time, torch
from otm.manifolds import build_manifold
from otm.metrics import energy_distance
torch.set_num_threads(1)
rows = []
for name, n in {points!r}:
    m = build_manifold(name)
    g = torch.Generator().manual_seed(0)
    x, y = m.random_uniform(n, g), m.random_uniform(n, g)
    t = time.perf_counter()
    energy_distance(m, x, y)
    rows.append(dict(manifold=name, n=n, s=time.perf_counter() - t,
                     peak_rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024))
print(json.dumps(rows))
"""


def child(code: str) -> list[dict]:
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    return json.loads(proc.stdout.strip().splitlines()[-1])


def scaling(args, out_dir: Path) -> dict:
    say("\n5. Scaling: time per outer iteration (otm, 1 run) and the process's peak memory so far "
        "(sizes in increasing order, one process per sweep)")
    sweeps = {"batch": args.batches, "n_train": args.n_trains, "dim": args.dims}
    res = {}
    for kind, values in sweeps.items():
        rows = child(SCALING_CHILD.format(root=str(ROOT), points=[(kind, v) for v in values], iters=args.scale_iters,
                                          compile=COMPILE))
        res[kind] = rows
        base = rows[0]
        say(f"  {kind:8} " + "  ".join(
            f"{r['value']}: {1e3 * r['s_per_iter']:.1f} ms ({r['s_per_iter'] / base['s_per_iter']:.2f}x), "
            f"{r['peak_rss_mb']:.0f} MB" for r in rows))
    rows = child(METRIC_CHILD.format(points=args.metric_points))
    res["energy_distance"] = rows
    say("  energy distance, n (S1: sorted closed form; SO(3): pairwise in 2048-row tiles): " + "  ".join(
        f"{r['manifold']} {r['n']}: {r['s']:.2f} s, {r['peak_rss_mb']:.0f} MB" for r in rows))
    plot_scaling(res, out_dir / "scaling.png")
    return res


def plot_scaling(res: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = {"batch": "batch size", "n_train": "training samples", "dim": "torus dimension d"}
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8), constrained_layout=True)
    for ax, (kind, label) in zip(axes, labels.items()):
        rows = res[kind]
        x = [r["value"] for r in rows]
        y = [1e3 * r["s_per_iter"] for r in rows]
        ax.loglog(x, y, "o-", label="measured")
        ax.loglog(x, [y[0] * v / x[0] for v in x], "k--", lw=0.8, label="linear in the size")
        ax.set_xlabel(label)
        ax.set_ylabel("ms per outer iteration")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    fig.suptitle("otm training step: cost against the work (S1; torus for d)")
    fig.savefig(path, dpi=130)
    plt.close(fig)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "outputs" / "bench"), help="parent folder of the timestamped output")
    ap.add_argument("--quick", action="store_true",
                    help="tiny sizes, otm's steps eager, no end-to-end runs (checks the wiring)")
    ap.add_argument("--skip-e2e", action="store_true", help="leave out section 4")
    args = ap.parse_args(argv)
    global COMPILE
    COMPILE = not args.quick
    if args.quick:
        args.repeats, args.iters, args.objective_iters, args.scale_iters = 2, 5, 20, 3
        args.batches, args.n_trains, args.dims = [64, 256], [1000, 4000], [1, 4]
        args.metric_points = [("s1", 1000), ("so3", 500)]
    else:
        args.repeats, args.iters, args.objective_iters, args.scale_iters = 5, 50, 1000, 60
        args.batches = [64, 512, 4096]
        args.n_trains = [1000, 10_000, 100_000]
        args.dims = [1, 8, 64]
        args.metric_points = [("s1", 1000), ("s1", 100_000), ("so3", 1000), ("so3", 10_000), ("so3", 20_000)]
    out_dir = Path(args.out) / datetime.now().strftime("%Y-%m-%d_%H-%M-%S")
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    info = {"date": datetime.now().isoformat(timespec="seconds"), "machine": platform.platform(),
            "processor": platform.processor() or platform.machine(), "cpus": os.cpu_count(),
            "torch": torch.__version__, "torch_default_threads": DEFAULT_THREADS, "python": platform.python_version(),
            "compile": COMPILE}
    say(f"otm bench {info['date']} on {info['machine']}, {info['cpus']} CPUs, torch {info['torch']} "
        f"(default threads {DEFAULT_THREADS})")
    result = {"info": info, "throughput": single_and_stacked(args), "objective": final_objective(args)}
    if not (args.quick or args.skip_e2e):
        result["end_to_end"] = end_to_end(args, out_dir)
    result["scaling"] = scaling(args, out_dir)
    result["wall_s"] = time.perf_counter() - t0
    (out_dir / "bench.json").write_text(json.dumps(result, indent=2) + "\n")
    say(f"\nwrote {out_dir / 'bench.json'} and {out_dir / 'scaling.png'} ({result['wall_s']:.0f} s)")


if __name__ == "__main__":
    main()
