"""Shared helpers: run `otm` as a user does, in a temporary folder."""

from __future__ import annotations

import compileall
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

# under pytest-xdist (`make test` runs two workers on two cores) each worker and the CLI runs it
# starts keep to one thread: torch's spinning threads would otherwise fight over the cores
if os.environ.get("PYTEST_XDIST_WORKER"):
    os.environ.setdefault("OMP_NUM_THREADS", "1")


def pytest_configure(config):
    """Byte-compile otm once, before the workers start: with PYTHONDONTWRITEBYTECODE set (as on CI's
    machine) each of the suite's few hundred CLI subprocesses would otherwise compile it again."""
    if not hasattr(config, "workerinput"):
        root = Path(__file__).resolve().parents[1]
        for folder in ("otm", "scripts", "benchmarks"):
            compileall.compile_dir(root / folder, quiet=1)

#: tiny sizes so a CLI run takes seconds; the paper's forward map only (the tests of the others name them)
TINY = ["optimizer.iterations=20", "optimizer.log_every=5", "data.n_train=256", "optimizer.phi_batch_size=128",
        "eval.n=200", "eval.n_exact=200", "eval.n_reference=5000", "eval.repeats=2", "eval.trajectory_steps=5",
        "map.empirical_samples=20000", "map.forward=gradient", "figures=false"]


def otm_cmd() -> list[str]:
    return [sys.executable, "-m", "otm"]


def run_otm(args: list[str], cwd: Path, check: bool = True, timeout: float = 300) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.run([*otm_cmd(), *args], cwd=cwd, capture_output=True, text=True, timeout=timeout, env=env)
    if check and proc.returncode != 0:
        raise AssertionError(f"otm {' '.join(args)} exited {proc.returncode}\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
    return proc


def run_otm_in_process(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    """`otm args` through the CLI's ``main`` in this process, from ``cwd``: the same composition, checks
    and messages as a subprocess, without its seconds of start-up; for runs that stop at start-up."""
    import contextlib
    import io

    from otm.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.chdir(cwd), contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            main(list(args))
            code = 0
        except SystemExit as e:
            code = e.code if isinstance(e.code, int) else 1
    return subprocess.CompletedProcess(["otm", *args], code, out.getvalue(), err.getvalue())


def run_until_checkpoint_then_sigterm(args: list[str], run_dir: Path, cwd: Path) -> tuple[int, str]:
    """Start `otm args`, send SIGTERM once run_dir/checkpoint.pt exists; (exit code, stderr)."""
    import signal
    import time

    proc = subprocess.Popen([*otm_cmd(), *args, f"hydra.run.dir={run_dir}"], cwd=cwd,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while not (run_dir / "checkpoint.pt").exists():
        if proc.poll() is not None or time.time() > deadline:
            proc.kill()
            _, err = proc.communicate(timeout=60)
            raise AssertionError(f"no checkpoint.pt in {run_dir} before the run ended or 120 s passed:\n{err[-2000:]}")
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    return proc.returncode, err


@pytest.fixture
def workdir(tmp_path: Path) -> Path:
    return tmp_path


@pytest.fixture(scope="session")
def _finished_tiny_run(tmp_path_factory) -> Path:
    base = tmp_path_factory.mktemp("finished_tiny_run")
    run_otm(["train", *TINY, "hydra.run.dir=run"], base)
    return base / "run"


@pytest.fixture
def finished_run(_finished_tiny_run: Path, workdir: Path) -> Path:
    """workdir/run: a copy of one finished `otm train` run at TINY sizes (trained once per test worker)."""
    run_dir = workdir / "run"
    shutil.copytree(_finished_tiny_run, run_dir)
    return run_dir


@pytest.fixture(autouse=True)
def _restore_process_state():
    """Every test leaves torch's default dtype and thread count, and sys.argv, as it found them
    (in-process CLI runs set the threads and argv; some tests switch to float64)."""
    import torch

    dtype, threads, argv = torch.get_default_dtype(), torch.get_num_threads(), list(sys.argv)
    yield
    torch.set_default_dtype(dtype)
    torch.set_num_threads(threads)
    sys.argv[:] = argv


@pytest.fixture
def float64():
    """Run the test in float64 (the fixture above restores the users' float32 afterwards)."""
    import torch

    torch.set_default_dtype(torch.float64)
    yield
