"""The tuning script (scripts/tune_filter.py): it pools each value's runs over the tuning seeds, marks the
value with the lowest pooled error, and refuses the evaluation seeds."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
from seed_tables import shown_folder  # noqa: E402
from tune_filter import tune_table  # noqa: E402


def _run(mse_position, mse_heading, nees=(1.0, 3.0)):
    return {"filters": ["gaussian"], "setups": {"default": {
        "errors": ["heading", "position"],
        "summary": {"gaussian": {"position_rmse": {"per_run": mse_position},
                                 "heading_rmse": {"per_run": mse_heading}, "nees": {"per_run": list(nees)}}},
        "compute": {"gaussian": {"wall_s_per_run": 1.0, "propagations": 10.0, "readings": 1.0}}}}}


def test_the_lowest_pooled_error_is_picked_from_every_run_of_every_seed():
    # value 1 is ahead on seed 0, but its seed-1 runs are far worse than value 2's: pooled, 2 wins
    runs = {("1", 0): _run([0.01, 0.01], [1.0, 1.0]), ("1", 1): _run([1.0, 1.0], [1.0, 1.0]),
            ("2", 0): _run([0.04, 0.04], [9.0, 9.0]), ("2", 1): _run([0.09, 0.09], [9.0, 9.0]),
            ("3", 0): {"error": 1, "message": "boom"}, ("3", 1): {"error": 1, "message": "boom"}}
    lines, payload, best = tune_table(runs, ["1", "2", "3"], [0, 1], "gaussian", ["heading", "position"], "position")
    assert best == "2"
    assert math.isclose(payload["2"]["pooled"]["position"][0], math.sqrt(0.065))
    assert payload["2"]["per_seed"] == {0: 0.2, 1: 0.3}
    assert any(ln.startswith("| **2** |") for ln in lines) and any(ln.startswith("| 3 | failed") for ln in lines)
    # the calibration statistics are means over the runs, not root mean squares
    assert "nees, mean" in lines[0] and math.isclose(payload["2"]["pooled"]["nees"][0], 2.0)
    # ranked on heading instead, value 1 wins
    assert tune_table(runs, ["1", "2"], [0, 1], "gaussian", ["heading", "position"], "heading")[2] == "1"


def test_evaluation_seeds_are_refused(tmp_path):
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "tune_filter.py"), "--key", "filter.gate",
                           "--values", "0", "2", "--rank", "position", "--seeds", "0", "1000",
                           "--out", str(tmp_path), "--", "model=se2_landmarks"], capture_output=True, text=True)
    assert proc.returncode == 2
    assert "only tuning seeds 0-9" in proc.stderr and "1000" in proc.stderr


def test_pages_name_run_folders_relative_to_the_repository_never_a_machine_path(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert shown_folder(tmp_path / "outputs" / "run") == "outputs/run"
    outside = tmp_path.parent / "elsewhere" / "bench"
    assert shown_folder(outside) == "a folder outside the repository (--out bench)"
