"""Fault injection: concurrent runs, dead owners, kills mid-write, stops after training, oversized
settings, resume misuse. Each failure gives the documented exit code, one line on stderr, and leaves
the earlier contents of the run folder as they were."""

from __future__ import annotations

import hashlib
import json
import multiprocessing
import os
import random
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from conftest import TINY, otm_cmd, run_otm
from otm.commands.rundir import LOCK, RunDir, claim_new

FILTER_TINY = ["optimizer.iterations=20", "optimizer.log_every=5", "filter.particles=100", "data.n_train=256",
               "eval.repeats=2", "eval.every=10", "model.exact.n_grid=200", "figures=false"]


def _one_error_line(proc) -> str:
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("otm: error:")]
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    return lines[0]


def _checksums(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file() and p.suffix != ".log"}


def _start(args: list[str], cwd: Path) -> subprocess.Popen:
    return subprocess.Popen([*otm_cmd(), *args], cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})


def _wait_for(path: Path, proc: subprocess.Popen, timeout: float = 120) -> None:
    deadline = time.time() + timeout
    while not path.exists():
        assert proc.poll() is None, f"the run ended before {path.name} appeared:\n{proc.stderr.read()[-2000:]}"
        assert time.time() < deadline, f"no {path} after {timeout} s"
        time.sleep(0.02)


# ---- folders: claims and locks ---------------------------------------------------------------------


def _claim(root: str, start, out) -> None:
    start.wait()
    out.put(str(claim_new(root, "%Y-%m-%d/run")))  # one name for all: as runs started in the same second


def test_runs_started_in_the_same_second_get_their_own_folders(tmp_path):
    ctx = multiprocessing.get_context("fork")
    root, start, queue = tmp_path / "outputs", ctx.Event(), ctx.Queue()
    procs = [ctx.Process(target=_claim, args=(str(root), start, queue)) for _ in range(10)]
    for p in procs:
        p.start()
    start.set()  # all ten claim at once
    for p in procs:
        p.join(60)
    folders = {queue.get(timeout=10) for _ in procs}
    assert len(folders) == 10 and all(Path(f).is_dir() for f in folders)
    assert sorted(Path(f).name for f in folders) == sorted(["run", *(f"run-{k}" for k in range(1, 10))])


def test_a_lock_names_its_owner_and_a_dead_owner_is_replaced(tmp_path):
    run = RunDir(tmp_path / "run")
    assert run.lock() is True and run.lock() is False  # this process holds it: taking it again is a no-op
    owner = json.loads(run.lock_file.read_text())
    assert owner["pid"] == os.getpid()
    run.unlock()
    assert not run.lock_file.exists()
    # a lock left by a process that died (kill -9): detected, reported, replaced
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    run.lock_file.write_text(json.dumps({"pid": dead.pid, "host": owner["host"], "since": "earlier"}))
    again = RunDir(run.path)
    assert again.lock() is True and again.stale_lock["pid"] == dead.pid
    again.unlock()


@pytest.mark.slow
def test_a_second_run_into_a_running_folder_is_refused_and_the_first_finishes_whole(workdir):
    run_dir = workdir / "shared"
    first = _start(["train", *TINY, "optimizer.iterations=150", "seed=0", f"hydra.run.dir={run_dir}"], workdir)
    _wait_for(run_dir / LOCK, first)
    second = run_otm(["train", *TINY, "seed=1", f"hydra.run.dir={run_dir}"], workdir, check=False)
    assert second.returncode == 2
    line = _one_error_line(second)
    assert "in use by pid" in line and str(first.pid) in line
    _, err = first.communicate(timeout=300)
    assert first.returncode == 0, err[-2000:]
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert metrics["status"] == "finished" and metrics["seed"] == 0 and "seed=0" in metrics["overrides"]
    overrides = (run_dir / ".hydra" / "overrides.yaml").read_text()
    assert "seed=0" in overrides and "seed=1" not in overrides
    state = torch.load(run_dir / "checkpoint.pt", weights_only=True)["trainer"]
    assert state["iteration"] == 150
    assert not (run_dir / LOCK).exists()


# ---- oversized settings: refused before training ---------------------------------------------------


@pytest.mark.parametrize("args, key", [
    (["manifold=so3", "eval.n_exact=100000"], "eval.n_exact=100000"),
    (["data.n_train=1000000000000"], "data.n_train=1000000000000"),
])
def test_what_does_not_fit_in_memory_is_refused_before_training(workdir, args, key):
    proc = run_otm(["train", *args, "hydra.run.dir=big"], workdir, check=False)
    assert proc.returncode == 2
    line = _one_error_line(proc)
    assert line.startswith(f"otm: error: {key}: needs about") and "GiB" in line and "available" in line
    assert not (workdir / "big" / "checkpoint.pt").exists()


def test_a_refused_run_leaves_no_empty_timestamped_folder(workdir):
    proc = run_otm(["train", "optimizer.lr=-1"], workdir, check=False)
    assert proc.returncode == 2
    proc = run_otm(["train", "manifold=s2"], workdir, check=False)
    assert proc.returncode == 2
    assert not any((workdir / "outputs").rglob("*.yaml")), list((workdir / "outputs").rglob("*"))


def test_a_run_folder_that_cannot_be_created_is_one_line(workdir):
    (workdir / "a_file").write_text("x")
    proc = run_otm(["train", *TINY, "hydra.run.dir=a_file/run"], workdir, check=False)
    assert proc.returncode == 2 and "cannot create the run folder" in _one_error_line(proc)


# ---- resume: the same rules as rerunning the command ------------------------------------------------


@pytest.mark.slow
def test_resume_refuses_other_settings_and_commands_and_leaves_a_finished_run_alone(workdir, finished_run):
    run_dir = finished_run
    before = _checksums(run_dir)

    proc = run_otm(["train", f"resume={run_dir}", "seed=5", "optimizer.lr=0.05"], workdir, check=False)
    assert proc.returncode == 2
    line = _one_error_line(proc)
    assert "seed=5 here, not in the run" in line and "optimizer.lr=0.05 here, not in the run" in line
    assert _checksums(run_dir) == before

    proc = run_otm(["train", f"resume={run_dir}"], workdir)  # finished: says so, does nothing
    assert "holds a finished run; nothing to do" in proc.stderr
    assert _checksums(run_dir) == before

    proc = run_otm(["filter", f"resume={run_dir}"], workdir, check=False)
    assert proc.returncode == 2 and "holds an `otm train` run" in _one_error_line(proc)
    assert _checksums(run_dir) == before

    proc = run_otm(["train", f"resume={run_dir}", "force=true"], workdir)  # asked: evaluates again
    assert json.loads((run_dir / "metrics.json").read_text())["status"] == "finished"


@pytest.mark.slow
def test_a_filter_run_is_not_resumed_by_train(workdir):
    run_dir = workdir / "filter_run"
    run_otm(["filter", *FILTER_TINY, f"hydra.run.dir={run_dir}"], workdir)
    before = _checksums(run_dir)
    proc = run_otm(["train", f"resume={run_dir}"], workdir, check=False)
    assert proc.returncode == 2 and "holds an `otm filter` run" in _one_error_line(proc)
    assert _checksums(run_dir) == before


# ---- stops and kills ------------------------------------------------------------------------------


@pytest.mark.slow
def test_ctrl_c_during_the_evaluation_records_interrupted_and_resumes(workdir):
    """checkpoint_every=0: the checkpoint appears at the end of training, then the exact LP (SO(3),
    n_exact 1500) takes a second or more: SIGINT, 0.3 s later, lands in the evaluation."""
    run_dir = workdir / "run"
    args = ["train", "manifold=so3", *TINY, "eval.n_exact=1500", "checkpoint_every=0", f"hydra.run.dir={run_dir}"]
    proc = _start(args, workdir)
    _wait_for(run_dir / "checkpoint.pt", proc)
    time.sleep(0.3)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGINT, err[-2000:]
    assert "Traceback" not in err and "KeyboardInterrupt" not in err
    status = json.loads((run_dir / "metrics.json").read_text())
    assert status["status"] == "interrupted" and status["signal"] == signal.SIGINT
    run_otm(args, workdir)  # the same command finishes it
    assert json.loads((run_dir / "metrics.json").read_text())["status"] == "finished"


@pytest.mark.slow
def test_kill_9_during_checkpoint_writes_always_resumes_from_a_good_checkpoint(workdir):
    """8 kills at random moments of a run that writes its checkpoint every iteration."""
    run_dir = workdir / "run"
    args = ["train", *TINY, "optimizer.iterations=100000", "checkpoint_every=1", "optimizer.log_every=1",
            "compile=false", f"hydra.run.dir={run_dir}"]
    rng = random.Random(0)
    last = -1
    for _ in range(8):
        proc = _start(args, workdir)
        if last < 0:
            _wait_for(run_dir / "checkpoint.pt", proc)
        else:
            _wait_for(run_dir / LOCK, proc)
        time.sleep(rng.uniform(0.0, 0.6))
        proc.kill()
        proc.wait(timeout=60)
        state = torch.load(run_dir / "checkpoint.pt", weights_only=True)["trainer"]  # always a whole file
        assert state["iteration"] >= last
        last = state["iteration"]
    assert last > 0
    finish = [a for a in args if not a.startswith("optimizer.iterations")] + [f"optimizer.iterations={last + 5}"]
    proc = run_otm(finish, workdir, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "resuming the interrupted run" in proc.stderr
    assert json.loads((run_dir / "metrics.json").read_text())["iterations"] == last + 5
    assert not list(run_dir.glob("*.tmp")) and not (run_dir / LOCK).exists()


@pytest.mark.slow
def test_runs_started_together_without_a_folder_get_one_each(workdir):
    """Runs without hydra.run.dir, started at once: each gets its own timestamped folder."""
    args = ["train", *TINY, "optimizer.iterations=2", "optimizer.log_every=1", "eval.repeats=1", "map.forward=gradient"]
    procs = [_start(args, workdir) for _ in range(4)]
    for p in procs:
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err[-2000:]
    folders = sorted((workdir / "outputs").glob("*/*"))
    assert len(folders) == 4, folders
    for f in folders:
        m = json.loads((f / "metrics.json").read_text())
        assert m["status"] == "finished" and (f / "checkpoint.pt").is_file()
        # outputs/<day>/<clock>, with -<k> after the clock where runs started in the same second
        time.strptime(f"{f.parent.name} {f.name[:8]}", "%Y-%m-%d %H-%M-%S")
        assert re.fullmatch(r"(-\d+)?", f.name[8:]), f.name
        assert not list(f.glob("*.png"))  # TINY sets figures=false
