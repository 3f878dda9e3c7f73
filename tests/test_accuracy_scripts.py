"""The accuracy scripts behind the README tables (`make accuracy`, `make filter-accuracy`), at tiny sizes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import TINY

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.slow  # end-to-end runs (subprocesses); `make test-fast` skips them


def _run(script: str, args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / script), *args], cwd=cwd, capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    return proc


def test_accuracy_table(tmp_path):
    out = tmp_path / "acc"
    _run("accuracy.py", ["--cases", "S1 Gaussians (1)", "--seeds", "0", "1", "--out", str(out), "--", *TINY],
         tmp_path)
    md = (out / "accuracy.md").read_text()
    # the learned map is the reported one (TINY: map.forward=gradient): one table, no chosen-map table
    assert md.count("| S1 Gaussians (1) |") == 1 and "failed" not in md and "forward map chosen" not in md
    table = json.loads((out / "accuracy.json").read_text())["table"]["S1 Gaussians (1)"]
    assert table["seeds"] == [0, 1]
    for key in ("ed_forward_ratio", "uvp_forward", "uvp_backward"):   # wrapped Gaussians: T* is known
        med, lo, hi = table["median_min_max"][key]
        assert 0 <= lo <= med <= hi, key


def test_filter_accuracy_table(tmp_path):
    out = tmp_path / "facc"
    _run("filter_accuracy.py", ["--cases", "S1 static", "S1 static, whole prior", "--seeds", "1000", "--out", str(out),
                                "--", "optimizer.iterations=20", "filter.particles=200", "data.n_train=256",
                                "eval.repeats=2", "model.exact.n_grid=500"], tmp_path)
    md = (out / "filter_accuracy.md").read_text()
    assert md.count("| S1 static |") == 1 and md.count("| S1 static, whole prior |") == 1 and "failed" not in md
    assert "SIR at OT's simulations" in md and "SIR at OT's train time" in md and "evaluation seeds" in md
    assert "S1 static: 1000;" in md
    runs = json.loads((out / "filter_accuracy.json").read_text())["runs"]
    assert len(runs) == 2 and all(r["mode_mass"] is not None for r in runs)
    # the shipped recipe moves a localised prior (its distance is reported), the paper's map the prior itself
    local, whole = runs
    assert local["ed_source_ratio"] > 0 and whole["ed_source_ratio"] is None
    # the equal-simulation SIR draws as many prior points as the map simulated
    assert local["sir_equal_simulations_particles"] == local["compute"]["ot"]["simulations"] > 256
    # the EnKF moved the same prior draws: a number of its own, in its own column
    assert local["ed_enkf_ratio"] > 0 and "| EnKF (in the chart) |" in md


TINY_FILTER = ["filter.simulations=2", "filter.steps=3", "filter.particles=60", "filter.iterations_first=10",
               "optimizer.iterations=3", "optimizer.batch_size=16", "filter.ed_ticks=[1,3]"]


def test_the_s1_benchmark_has_every_row_of_the_protocol(tmp_path):
    out = tmp_path / "s1"
    # one setup (known velocity) keeps it short; the benchmark runs both
    _run("filter_benchmark.py", ["s1", "--seeds", "1000", "--out", str(out), "--", *TINY_FILTER,
                                 "~filter.u_assumed.unknown"], tmp_path)
    md = (out / "benchmark.md").read_text()
    for row in ("| OT |", "| ABC (OT's localised prior, no map) |", "| SIR (ESS < N/2) |", "| regularised SIR |",
                "| EnKF (in the chart) |", "| exact (grid) |", "| SIR at OT's wall time, N = ",
                "| SIR at OT's simulations, N = "):
        assert md.count(row) == 1, row
    assert "seeds [1000] (evaluation seeds" in md and "failed" not in md
    configs = json.loads((out / "benchmark.json").read_text())["configs"]
    ot = configs["N = 1000/known"]["ot"]
    assert ot["angle"][1] <= ot["angle"][0] <= ot["angle"][2] and float(ot["simulations_per_run"]) > 0
    assert (out / "benchmark.png").is_file()
