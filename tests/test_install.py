"""otm as a user installs it: `pip install <clone>` and a built wheel (non-editable), run from another folder.

Slow (a fresh venv, pip resolving otm's dependencies): `make test` runs it, `make test-fast` skips it.
The pinned CPU torch comes from the same place `make install` takes it (TORCH, default torch==2.13.0).
"""

from __future__ import annotations

import os
import re
import subprocess
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
TORCH = os.environ.get("TORCH", "torch==2.13.0")
TINY_TRAIN = ["optimizer.iterations=10", "optimizer.log_every=5", "data.n_train=256", "optimizer.phi_batch_size=64",
              "eval.n=100", "eval.n_exact=100", "eval.n_reference=2000", "eval.repeats=2", "eval.trajectory_steps=3"]
TINY_FILTER = ["optimizer.iterations=10", "optimizer.log_every=5", "filter.particles=100", "data.n_train=256",
               "eval.repeats=2", "eval.every=5", "model.exact.n_grid=200"]

pytestmark = pytest.mark.slow


def _run(cmd: list[str], cwd: Path, env: dict | None = None, timeout: float = 900) -> subprocess.CompletedProcess:
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, f"{' '.join(map(str, cmd))} exited {proc.returncode}\n{proc.stdout[-2000:]}\n{proc.stderr[-3000:]}"
    return proc


def _readme_api_block() -> str:
    text = (ROOT / "README.md").read_text()
    section = text.split("\n## Python API\n", 1)[1].split("\n## ", 1)[0]
    (code,) = re.findall(r"```python\n(.*?)```", section, flags=re.S)
    return code


def _check_installed(env_dir: Path, elsewhere: Path) -> None:
    """Everything a new user runs first, from a folder that is not the clone."""
    py, otm = env_dir / "bin" / "python", env_dir / "bin" / "otm"
    where = _run([str(py), "-c", "import otm, pathlib; print(pathlib.Path(otm.__file__).parent)"], elsewhere).stdout
    assert str(ROOT) not in where and "site-packages" in where, where  # the installed copy, not the clone
    assert "config groups" in _run([str(otm), "--help"], elsewhere).stdout
    assert "optimizer.iterations=8000" in _run([str(otm), "train", "--help"], elsewhere).stdout
    assert "inner_steps: 10" in _run([str(otm), "train", "--cfg", "job"], elsewhere).stdout
    _run([str(otm), "train", *TINY_TRAIN, "hydra.run.dir=t"], elsewhere)
    _run([str(otm), "filter", *TINY_FILTER, "hydra.run.dir=f"], elsewhere)
    for run in ("t", "f"):
        assert '"status": "finished"' in (elsewhere / run / "metrics.json").read_text()
    (elsewhere / "api.py").write_text(_readme_api_block())
    _run([str(py), "api.py"], elsewhere)


def _venv(path: Path) -> Path:
    venv.EnvBuilder(with_pip=True).create(path)
    py = str(path / "bin" / "python")
    _run([py, "-m", "pip", "install", "-q", TORCH], path)
    return path


def test_pip_install_of_the_clone_and_of_a_wheel_run_from_elsewhere(tmp_path):
    env_dir = _venv(tmp_path / "venv")
    py = str(env_dir / "bin" / "python")
    _run([py, "-m", "pip", "install", "-q", str(ROOT)], tmp_path)  # not -e: the configs must travel
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    _check_installed(env_dir, elsewhere)

    wheels = tmp_path / "wheels"
    _run([py, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(wheels), str(ROOT)], tmp_path)
    (wheel,) = wheels.glob("otm-*.whl")
    _run([py, "-m", "pip", "uninstall", "-q", "-y", "otm"], tmp_path)
    _run([py, "-m", "pip", "install", "-q", str(wheel)], tmp_path)
    elsewhere = tmp_path / "elsewhere_wheel"
    elsewhere.mkdir()
    # the wheel holds the same files: its configs must travel (the full round was run on the clone's install)
    otm = env_dir / "bin" / "otm"
    assert "config groups" in _run([str(otm), "--help"], elsewhere).stdout
    _run([str(otm), "filter", *TINY_FILTER, "hydra.run.dir=f"], elsewhere)
    assert '"status": "finished"' in (elsewhere / "f" / "metrics.json").read_text()
