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
    # a row in the main table and one in the chosen-map-against-the-paper's-map table
    assert md.count("| S1 Gaussians (1) |") == 2 and "failed" not in md and "forward map chosen" in md
    table = json.loads((out / "accuracy.json").read_text())["table"]["S1 Gaussians (1)"]
    assert table["seeds"] == [0, 1]
    med, lo, hi = table["median_min_max"]["ed_forward_ratio"]
    assert lo <= med <= hi


def test_filter_accuracy_table(tmp_path):
    out = tmp_path / "facc"
    _run("filter_accuracy.py", ["--cases", "S1 static", "S1 static, whole prior", "--seeds", "0", "--out", str(out),
                                "--", "optimizer.iterations=20", "filter.particles=200", "data.n_train=256",
                                "eval.repeats=2", "model.exact.n_grid=500"], tmp_path)
    md = (out / "filter_accuracy.md").read_text()
    assert md.count("| S1 static |") == 1 and md.count("| S1 static, whole prior |") == 1 and "failed" not in md
    runs = json.loads((out / "filter_accuracy.json").read_text())["runs"]
    assert len(runs) == 2 and all(r["mode_mass"] is not None for r in runs)
    # the shipped recipe moves a localised prior (its distance is reported), the paper's map the prior itself
    local, whole = runs
    assert local["ed_source_ratio"] > 0 and whole["ed_source_ratio"] is None
    assert 0.0 <= local["kuiper_p_ot"] <= 1.0


def test_scaling_filter_table(tmp_path):
    out = tmp_path / "scal"
    _run("scaling_filter.py", ["--dims", "1", "2", "--n", "60", "--particles", "40", "--dim-for-n", "2",
                               "--out", str(out), "--", "filter.simulations=2", "filter.steps=3",
                               "filter.iterations_first=10", "optimizer.iterations=3", "optimizer.batch_size=16",
                               "model.exact.n_grid=256",
                               "filter.ed_ticks=[1,3]"], tmp_path)
    md = (out / "scaling_filter.md").read_text()
    assert "| 1 | 60 |" in md and "| 2 | 60 |" in md and "| 2 | 40 |" in md and "failed" not in md
    assert "- d = 1: exact MSE" in md
    runs = json.loads((out / "scaling_filter.json").read_text())["runs"]
    assert [(r["d"], r["n"]) for r in runs] == [(1, 60), (2, 60), (2, 40)]
    assert all(r["sir_ess"] <= r["n"] for r in runs) and (out / "scaling.png").is_file()
