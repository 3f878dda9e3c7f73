"""`otm` as a user runs it: subprocess, temporary folder, tiny sizes."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import TINY, run_otm, run_until_checkpoint_then_sigterm

EXPECTED_FILES = ["checkpoint.pt", "samples.npz", "metrics.json", ".hydra/config.yaml", "train.log"]
SHAPES = {"s1": (), "se2": (3,), "so3": (3, 3)}


def test_top_level_help_lists_groups(workdir):
    out = run_otm(["--help"], workdir).stdout
    for word in ["train", "manifold", "distribution", "network", "optimizer", "so3", "s1_mixture"]:
        assert word in out


def test_train_help_and_cfg_job(workdir):
    out = run_otm(["train", "--help"], workdir).stdout
    assert "config groups" in out and "distribution" in out and "s1_mixture" in out
    # every key with its default and meaning, from otm/settings.py
    for line in ["optimizer.iterations=8000", "data.n_train=100000", "eval.every=0", "network.input_gain=auto"]:
        assert line in out, line
    assert "model " not in out  # the filter's groups are not train's
    cfg = run_otm(["train", "--cfg", "job", "manifold=so3"], workdir).stdout
    assert "name: so3" in cfg and "kind: loop" in cfg


@pytest.mark.slow
@pytest.mark.parametrize("manifold", ["s1", "se2", "so3"])
def test_train_writes_every_output(workdir, manifold):
    run_dir = workdir / "run"
    run_otm(["train", f"manifold={manifold}", *TINY, "map.forward=auto", "figures=true", f"hydra.run.dir={run_dir}"],
            workdir)
    for f in EXPECTED_FILES:
        assert (run_dir / f).is_file(), f
    assert list(run_dir.glob("*.png"))
    s = np.load(run_dir / "samples.npz")
    for key in ["source", "target", "forward", "backward"]:
        assert s[key].shape == (200, *SHAPES[manifold])
    assert s["trajectory"].shape == (5, 200, *SHAPES[manifold])
    np.testing.assert_allclose(s["trajectory"][0], s["source"], atol=1e-5)
    m = json.loads((run_dir / "metrics.json").read_text())
    for key in ["ed_forward", "ed_forward_floor", "ed_backward", "ed_backward_floor", "cost_forward",
                "cost_backward", "cost_exact", "cost_forward_ratio", "train_wall_time_s"]:
        assert np.isfinite(m[key]), key
    if manifold == "s1":
        assert "map_rms_forward" in m and "map_rms_backward" in m
    # on the circle phi is its entropic part alone by default: the log says the iterations train U only
    assert ("the iterations train U" in (run_dir / "train.log").read_text()) is (manifold == "s1")
    # the circle's P and Q (wrapped Gaussians) know their optimal map: the maps' L2-UVP against it
    known = ("uvp_forward", "uvp_backward", "p95_forward", "p95_backward")
    assert all((k in m) is (manifold == "s1") for k in known)
    if manifold == "s1":
        assert all(0 <= m[k] < 1e4 for k in known)
        assert (m["forward_map"] == "gradient") is ("uvp_forward_gradient" not in m)
        assert m["uvp_forward_between_samples"] >= 0   # the circle's exact solver between the training samples
    # the chosen forward map, and the paper's on the same draws (the networks' score in a sweep)
    assert m["forward_map"] in ("gradient", "semi_discrete", "semi_discrete_refined", "empirical")
    if manifold != "s1":
        assert m["forward_map"] != "empirical"   # only the circle has a fast exact solver
    assert np.isfinite(m["ed_forward_ratio_gradient"]) and np.isfinite(m["objective_over_exact_cost"])
    if m["forward_map"] == "gradient":
        assert m["ed_forward_ratio_gradient"] == m["ed_forward_ratio"]


@pytest.mark.slow
def test_seed_makes_runs_reproducible(workdir, finished_run):
    # seeds 1 and 0 as one sweep (one process), seed 0 (the default) alone: the same numbers, whatever ran
    # before it in the sweep
    run_otm(["train", "-m", *TINY, "seed=1,0", "hydra.sweep.dir=sweep"], workdir)
    c, a, b = workdir / "sweep" / "0", workdir / "sweep" / "1", finished_run
    assert json.loads((a / "metrics.json").read_text())["seed"] == 0
    sa, sb, sc = (np.load(d / "samples.npz") for d in (a, b, c))
    np.testing.assert_array_equal(sa["forward"], sb["forward"])
    assert not np.array_equal(sa["forward"], sc["forward"])


def _networks(path: Path):
    state = torch.load(path, weights_only=True)["trainer"]
    return {k: v for net in ("phi", "field") for k, v in ((f"{net}.{n}", t) for n, t in state[net].items())}


@pytest.mark.slow
def test_sigterm_then_resume_equals_uninterrupted_run(workdir):
    # log_every 7 against checkpoints every 10: the stop falls inside a logging interval, whose partial
    # sum of J the checkpoint carries, so the resumed history equals the uninterrupted one
    args = [*TINY, "optimizer.iterations=120", "checkpoint_every=10", "optimizer.log_every=7"]
    full = workdir / "full"
    run_otm(["train", *args, f"hydra.run.dir={full}"], workdir)

    cut = workdir / "cut"
    returncode, err = run_until_checkpoint_then_sigterm(["train", *args], cut, workdir)
    assert returncode != 0, "the run should stop on SIGTERM"
    assert "Traceback" not in err and "resume" in err
    stopped_at = torch.load(cut / "checkpoint.pt", weights_only=True)["trainer"]["iteration"]
    assert 0 < stopped_at < 120

    first_part = torch.load(cut / "checkpoint.pt", weights_only=True)["trainer"]["train_seconds"]
    run_otm(["train", f"resume={cut}"], workdir)
    a, b = _networks(full / "checkpoint.pt"), _networks(cut / "checkpoint.pt")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert json.loads((cut / "history.json").read_text()) == json.loads((full / "history.json").read_text())
    # the training time counts both sessions
    assert json.loads((cut / "metrics.json").read_text())["train_wall_time_s"] > first_part > 0


@pytest.mark.slow
def test_s1_case_1_splits_mass_both_ways(workdir):
    """The paper's point: half of P moves clockwise, half counter-clockwise (not a rotation by pi).
    On S1 the forward map is the entropic part's (fitted before training), so 100 iterations do."""
    run_dir = workdir / "split"
    run_otm(["train", "manifold=s1", "optimizer.iterations=100", "data.n_train=4000", "optimizer.phi_batch_size=256",
             "eval.n=1000", "map.forward=gradient", "eval.n_reference=20000", "eval.repeats=1",
             f"hydra.run.dir={run_dir}"], workdir)
    s = np.load(run_dir / "samples.npz")
    step = np.remainder(s["forward"] - s["source"] + np.pi, 2 * np.pi) - np.pi
    clockwise = np.mean(step < 0)
    assert 0.35 < clockwise < 0.65
    assert np.mean(np.abs(step)) < 0.8 * np.pi  # a rotation by pi would move every point by pi


def test_bad_value_fails_with_one_line(workdir):
    proc = run_otm(["train", "optimizer.lr=-1"], workdir, check=False)
    assert proc.returncode == 2
    assert "optimizer.lr" in proc.stderr and "Traceback" not in proc.stderr
    proc = run_otm(["train", "manifold=s1", "distribution=so3"], workdir, check=False)
    (line,) = [ln for ln in proc.stderr.splitlines() if ln.startswith("otm: error:")]
    assert proc.returncode == 2 and "distribution.source" in line and "for this manifold" in line
    proc = run_otm(["train", "optimizer.lrr=1"], workdir, check=False)
    (line,) = [ln for ln in proc.stderr.splitlines() if ln.startswith("otm: error:")]
    assert proc.returncode == 2 and "optimizer.lrr" in line and "Traceback" not in proc.stderr
    proc = run_otm(["train", "manifold=s2"], workdir, check=False)
    (line,) = [ln for ln in proc.stderr.splitlines() if ln.startswith("otm: error:")]
    assert proc.returncode == 2 and "manifold/s2" in line and "so3" in line


@pytest.mark.slow
def test_new_run_never_writes_into_an_existing_run_folder(workdir, finished_run):
    run_dir = finished_run
    before = {p.name: p.read_bytes() for p in [run_dir / "metrics.json", run_dir / "checkpoint.pt",
                                                run_dir / ".hydra" / "config.yaml"]}
    proc = run_otm(["train", *TINY, "seed=5", f"hydra.run.dir={run_dir}"], workdir, check=False)
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("otm: error:")]
    assert len(lines) == 1 and "already holds a run" in lines[0] and "resume=" in lines[0]
    assert "Traceback" not in proc.stderr
    after = {p.name: p.read_bytes() for p in [run_dir / "metrics.json", run_dir / "checkpoint.pt",
                                               run_dir / ".hydra" / "config.yaml"]}
    assert after == before


@pytest.mark.slow
def test_numerical_fault_stops_keeps_checkpoint_and_records_failure(workdir):
    """lr = 300 blows the Euclidean networks up within a few iterations (seed 0: at iteration 4)."""
    run_dir = workdir / "nan"
    proc = run_otm(["train", "manifold=euclidean", *TINY, "optimizer.lr=300", "optimizer.lr_final=300",
                    "optimizer.schedule=constant", "optimizer.iterations=50", "optimizer.log_every=1",
                    "checkpoint_every=1", f"hydra.run.dir={run_dir}"], workdir, check=False)
    assert proc.returncode == 1
    assert "non-finite objective or gradient at iteration" in proc.stderr and "Traceback" not in proc.stderr
    m = json.loads((run_dir / "metrics.json").read_text())
    assert m["status"] == "failed" and m["iteration"] >= 2 and "non-finite" in m["error"]
    state = torch.load(run_dir / "checkpoint.pt", weights_only=True)["trainer"]
    assert state["iteration"] < m["iteration"]
    assert all(torch.isfinite(v).all() for v in state["phi"].values())


def _one_error_line(proc) -> str:
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("otm: error:")]
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    return lines[0]


@pytest.mark.slow
def test_resume_refuses_checkpoint_of_another_network_shape(workdir, finished_run):
    run_dir = finished_run
    before = (run_dir / "checkpoint.pt").read_bytes()
    proc = run_otm(["train", f"resume={run_dir}", "network.width=16"], workdir, check=False)
    assert proc.returncode == 2
    assert "network" in _one_error_line(proc)
    assert (run_dir / "checkpoint.pt").read_bytes() == before


@pytest.mark.slow
def test_resume_refuses_code_payload_and_corrupt_checkpoint(workdir, finished_run):
    import pickle

    class Payload:
        def __reduce__(self):
            return (exec, ("open(%r, 'w').write('pwned')" % str(workdir / "ran"),))

    run_dir = finished_run
    ckpt = run_dir / "checkpoint.pt"
    good = ckpt.read_bytes()
    for bad in (pickle.dumps({"trainer": Payload()}), good[: len(good) // 3]):
        ckpt.write_bytes(bad)
        proc = run_otm(["train", f"resume={run_dir}", "force=true"], workdir, check=False)
        assert proc.returncode == 2
        assert "checkpoint.pt" in _one_error_line(proc)
        assert ckpt.read_bytes() == bad  # refused, nothing overwritten
    assert not (workdir / "ran").exists()


def test_run_goes_on_when_its_console_reader_goes(workdir):
    """`otm train ... | head`: the reader stops after a few bytes; the run still finishes and says so."""
    import os
    import subprocess

    from conftest import otm_cmd

    run_dir = workdir / "run"
    proc = subprocess.Popen([*otm_cmd(), "train", *TINY, f"hydra.run.dir={run_dir}"], cwd=workdir,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    assert proc.stdout.read(20)
    proc.stdout.close()
    assert proc.wait(timeout=300) == 0
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert metrics["status"] == "finished"
    assert "iteration" in (run_dir / "train.log").read_text()
