"""otm as a user installs it: `pip install <clone>` (non-editable), run from another folder, and its wheel.

Each install goes into a folder of its own (`pip install --target`, no dependencies: this
environment's torch, Hydra and the rest serve it), so the test sees what a non-editable install
carries, the shipped configs above all, without resolving otm's dependencies again. Slow: `make test`
runs it, `make test-fast` skips it.
"""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
TINY_TRAIN = ["optimizer.iterations=10", "optimizer.log_every=5", "data.n_train=256", "optimizer.phi_batch_size=64",
              "eval.n=100", "eval.n_exact=100", "eval.n_reference=2000", "eval.repeats=2", "eval.trajectory_steps=3"]
TINY_FILTER = ["optimizer.iterations=10", "optimizer.log_every=5", "filter.particles=100", "data.n_train=256",
               "eval.repeats=2", "eval.every=5", "model.exact.n_grid=200"]

pytestmark = pytest.mark.slow


def _run(cmd: list[str], cwd: Path, env: dict | None = None, timeout: float = 900) -> subprocess.CompletedProcess:
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, f"{' '.join(map(str, cmd))} exited {proc.returncode}\n{proc.stdout[-2000:]}\n{proc.stderr[-3000:]}"
    return proc


#: the Python API from the installed copy, at a few iterations (tests/test_api.py runs the README's block)
API_SMOKE = """
import numpy as np
from otm import fit_transport, manifolds
rng = np.random.default_rng(0)
P, Q = rng.uniform(0.0, 1.0, 300), rng.uniform(2.0, 3.0, 300)
m = fit_transport(manifolds.Circle(), P, Q, iterations=5, seed=0)
moved = m.forward(P[:50])
assert isinstance(moved, np.ndarray) and moved.shape == (50,) and np.isfinite(moved).all()
print("api ok")
"""


def _check_installed(target: Path, elsewhere: Path, full: bool = True) -> None:
    """Everything a new user runs first, from a folder that is not the clone, with the copy in ``target``."""
    env = {**os.environ, "PYTHONPATH": str(target)}
    py, otm = sys.executable, [sys.executable, "-m", "otm"]
    where = _run([py, "-c", "import otm, pathlib; print(pathlib.Path(otm.__file__).parent)"], elsewhere, env).stdout
    assert where.strip() == str(target / "otm"), where  # the installed copy, not the clone
    assert (target / "bin" / "otm").is_file()            # the console script
    assert "config groups" in _run([*otm, "--help"], elsewhere, env).stdout
    _run([*otm, "filter", *TINY_FILTER, "hydra.run.dir=f"], elsewhere, env)
    assert '"status": "finished"' in (elsewhere / "f" / "metrics.json").read_text()
    if not full:
        return
    assert "optimizer.iterations=8000" in _run([*otm, "train", "--help"], elsewhere, env).stdout
    assert "inner_steps: 10" in _run([*otm, "train", "--cfg", "job"], elsewhere, env).stdout
    _run([*otm, "train", *TINY_TRAIN, "hydra.run.dir=t"], elsewhere, env)
    assert '"status": "finished"' in (elsewhere / "t" / "metrics.json").read_text()
    (elsewhere / "api.py").write_text(API_SMOKE)
    assert "api ok" in _run([py, "api.py"], elsewhere, env).stdout


def _pip(*args: str, cwd: Path) -> None:
    _run([sys.executable, "-m", "pip", "-q", *args], cwd)


def test_pip_install_of_the_clone_runs_from_elsewhere_and_its_wheel_holds_the_same_files(tmp_path):
    clone = tmp_path / "clone"
    _run(["git", "clone", "-q", str(ROOT), str(clone)], tmp_path)   # what is committed, as a user gets it
    target = tmp_path / "site"
    _pip("install", "--no-deps", "--no-build-isolation", "--target", str(target), str(clone), cwd=tmp_path)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    _check_installed(target, elsewhere)

    # a wheel built from the clone (what an index would serve) carries the files the install above ran,
    # the shipped configs among them
    wheels = tmp_path / "wheels"
    _pip("wheel", "--no-deps", "--no-build-isolation", "-w", str(wheels), str(clone), cwd=tmp_path)
    (wheel,) = wheels.glob("otm-*.whl")
    with zipfile.ZipFile(wheel) as z:
        in_wheel = {n for n in z.namelist() if n.startswith("otm/")}
    installed = {p.relative_to(target).as_posix() for p in (target / "otm").rglob("*")
                 if p.is_file() and "__pycache__" not in p.parts}
    assert in_wheel == installed
    assert any(n.startswith("otm/conf/") and n.endswith(".yaml") for n in in_wheel)
