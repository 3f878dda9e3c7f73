"""`make reproduce-quick`: the whole figure pipeline at tiny sizes, so its wiring cannot rot."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))

from reproduce import FIGURES  # noqa: E402

pytestmark = pytest.mark.slow  # end-to-end runs (subprocesses); `make test-fast` skips them


def test_reproduce_quick_writes_every_figure_and_results(tmp_path):
    out = tmp_path / "repro"
    docs = tmp_path / "docs"
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "reproduce.py"), "--quick", "--out", str(out),
                           "--docs", str(docs)], cwd=tmp_path, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    # one start and one end line per figure
    for fig in FIGURES:
        assert f"[start] {fig.paper}" in proc.stdout and f"[done ] {fig.paper}" in proc.stdout
    page = (out / "RESULTS.md").read_text()
    assert len(FIGURES) == 8 and sum(len(f.images) for f in FIGURES) == 15
    for fig in FIGURES:
        assert f"## {fig.paper}" in page
        for i in range(len(fig.images)):
            name = f"{fig.key}_{i + 1}.png"
            assert (out / name).stat().st_size > 10_000, name
            assert f"]({name})" in page
            assert (docs / name).is_file()
    assert (docs / "results.md").read_text() == page
    assert "time-avg MSE, known" in page and "time-avg MSE, unknown" in page
    assert "mass near each consistent state" in page
