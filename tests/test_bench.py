"""`make bench` wiring at tiny sizes: it runs, prints its tables and writes bench.json (no timing is asserted)."""

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

pytestmark = pytest.mark.slow  # end-to-end runs (subprocesses); `make test-fast` skips them


def test_bench_quick_writes_its_tables(tmp_path):
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench.py"), "--quick", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    for heading in ("Throughput", "Final objective", "Scaling"):
        assert heading in proc.stdout
    (run,) = tmp_path.iterdir()
    result = json.loads((run / "bench.json").read_text())
    assert (run / "scaling.png").stat().st_size > 10_000
    for name in ("s1", "se2", "so3"):
        r = result["throughput"][name]
        assert r["compiled"] is False and r["first_step_s"]["single"] > 0  # --quick: eager steps
        for key in ("reference", "reference_1_thread", "otm_eager", "otm", "otm_k10_per_run"):
            assert r[key]["min"] <= r[key]["median"] <= r[key]["max"] and r[key]["min"] > 0
        assert math.isfinite(r["ratio_single"]) and math.isfinite(r["ratio_k10"])
    assert result["info"]["compile"] is False
    assert len(result["objective"]["otm"]) == len(result["objective"]["reference"]) == 2
    assert all(math.isfinite(v) for v in result["objective"]["otm"] + result["objective"]["reference"])
    assert [r["value"] for r in result["scaling"]["batch"]] == [64, 256]
    assert all(r["peak_rss_mb"] > 0 for r in result["scaling"]["energy_distance"])
