"""Preemption: a run stopped by SIGTERM leaves a checkpoint, and the same command resumes it."""

from __future__ import annotations

import json
import signal
import subprocess
import time
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf

from conftest import TINY, otm_cmd, run_otm, run_until_checkpoint_then_sigterm
from otm.commands.rundir import RunDir

#: 150 iterations (about 4 s here): the signal, sent once the first checkpoint (iteration 10) is on disk,
#: lands well before the run ends
ITERATIONS = 150
ARGS = ["train", *TINY, f"optimizer.iterations={ITERATIONS}", "checkpoint_every=10", "optimizer.log_every=10"]

pytestmark = pytest.mark.slow  # end-to-end runs (subprocesses); `make test-fast` skips them


def _iteration(run_dir: Path) -> int:
    return torch.load(run_dir / "checkpoint.pt", weights_only=True)["trainer"]["iteration"]


def _error_lines(stderr: str) -> list[str]:
    return [ln for ln in stderr.splitlines() if ln.startswith("otm: error:")]


def test_sigterm_then_the_same_command_resumes(workdir):
    run_dir = workdir / "run"
    code, err = run_until_checkpoint_then_sigterm(ARGS, run_dir, workdir)
    assert code == 128 + signal.SIGTERM, err[-2000:]
    assert "Traceback" not in err and "checkpoint saved" in err
    stopped = _iteration(run_dir)
    assert 0 < stopped < ITERATIONS
    status = json.loads((run_dir / "metrics.json").read_text())
    assert status["status"] == "interrupted" and status["iteration"] == stopped and status["signal"] == 15
    assert f"optimizer.iterations={ITERATIONS}" in status["overrides"]

    proc = run_otm([*ARGS, f"hydra.run.dir={run_dir}"], workdir)
    assert [ln for ln in proc.stderr.splitlines() if "resuming" in ln] == [
        f"otm: resuming the interrupted run in {run_dir} (checkpoint.pt, same overrides)"]
    assert f"resumed from {run_dir / 'checkpoint.pt'} at iteration {stopped}" in proc.stdout
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert metrics["status"] == "finished" and metrics["iterations"] == _iteration(run_dir) == ITERATIONS
    history = json.loads((run_dir / "history.json").read_text())
    # the resumed run continued the first one's log
    assert history["iteration"] == list(range(10, ITERATIONS + 1, 10))

    # finished now: the same command is refused and changes nothing
    before = (run_dir / "metrics.json").read_bytes()
    proc = run_otm([*ARGS, f"hydra.run.dir={run_dir}"], workdir, check=False)
    assert proc.returncode == 2 and "already holds a run" in _error_lines(proc.stderr)[0]
    assert (run_dir / "metrics.json").read_bytes() == before


def test_other_overrides_are_refused_and_a_hard_killed_run_resumes(workdir):
    run_dir = workdir / "run"
    code, _ = run_until_checkpoint_then_sigterm(ARGS, run_dir, workdir)
    assert code == 128 + signal.SIGTERM
    ckpt = (run_dir / "checkpoint.pt").read_bytes()
    proc = run_otm([*ARGS, "seed=5", "network.width=16", f"hydra.run.dir={run_dir}"], workdir, check=False)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    (line,) = _error_lines(proc.stderr)
    assert "interrupted run with other overrides" in line
    assert "seed=5 here, not in the run" in line and "network.width=16 here, not in the run" in line
    assert (run_dir / "checkpoint.pt").read_bytes() == ckpt

    # killed without a chance to write its status (SIGKILL, a node failure): checkpoint.pt, no metrics.json
    (run_dir / "metrics.json").unlink()
    stopped = _iteration(run_dir)
    proc = run_otm([*ARGS, f"hydra.run.dir={run_dir}"], workdir)
    assert "otm: resuming the interrupted run" in proc.stderr
    assert f"at iteration {stopped}" in proc.stdout
    assert json.loads((run_dir / "metrics.json").read_text())["iterations"] == ITERATIONS


def test_sweep_job_interrupted_then_the_same_sweep_resumes_it(workdir):
    """A sweep stopped by SIGTERM during job 0; running the sweep again into its folder (as a requeue
    does for its job) resumes job 0 and runs job 1."""
    args = [*ARGS[:1], "-m", *ARGS[1:], "seed=0,1", "hydra.sweep.dir=sweep"]
    job0 = workdir / "sweep" / "0"
    proc = subprocess.Popen([*otm_cmd(), *args], cwd=workdir, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True)
    deadline = time.time() + 120
    while not (job0 / "checkpoint.pt").exists() and time.time() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM, err[-2000:]
    assert json.loads((job0 / "metrics.json").read_text())["status"] == "interrupted"
    assert not (workdir / "sweep" / "1").exists()  # the signal stopped the sweep
    stopped = _iteration(job0)

    proc = run_otm(args, workdir)
    assert f"otm: resuming the interrupted run in {job0.resolve()}" in proc.stderr
    assert f"at iteration {stopped}" in proc.stdout
    rows = (workdir / "sweep" / "summary.csv").read_text().splitlines()
    assert [r.split(",")[:2] for r in rows[1:]] == [["0", "ok"], ["1", "ok"]]
    assert all(json.loads((workdir / "sweep" / j / "metrics.json").read_text())["iterations"] == ITERATIONS
               for j in ("0", "1"))


def _folder(path: Path, overrides: list[str], metrics: dict | None, checkpoint: bool = True) -> Path:
    (path / ".hydra").mkdir(parents=True)
    OmegaConf.save(OmegaConf.create(overrides), path / ".hydra" / "overrides.yaml")
    if checkpoint:
        (path / "checkpoint.pt").write_bytes(b"x")
    if metrics is not None:
        (path / "metrics.json").write_text(json.dumps(metrics))
    return path


def _refusal(path: Path, overrides: list[str]) -> str | None:
    return RunDir(path).admit("train", overrides).refusal


def test_which_explicit_folders_a_run_may_take(tmp_path):
    same = ["seed=1", "optimizer.lr=0.001", "hydra.run.dir=x"]
    assert _refusal(tmp_path / "new", same) is None
    finished = _folder(tmp_path / "finished", ["seed=1", "optimizer.lr=0.001"], {"ed_forward_ratio": 1.0})
    failed = _folder(tmp_path / "failed", ["seed=1", "optimizer.lr=0.001"], {"status": "failed", "error": "nan"})
    for d in (finished, failed):
        assert "already holds a run" in _refusal(d, same)
    killed = _folder(tmp_path / "killed", ["seed=1", "optimizer.lr=0.001"], None)
    assert _refusal(killed, ["optimizer.lr=0.001", "seed=1"]) is None  # order does not matter
    assert "optimizer.lr=0.01 here, optimizer.lr=0.001 in the run" in _refusal(
        killed, ["seed=1", "optimizer.lr=0.01"])
    stopped = _folder(tmp_path / "stopped", ["seed=1", "optimizer.lr=0.001"],
                      {"status": "interrupted", "overrides": ["seed=1", "optimizer.lr=0.001"]})
    assert _refusal(stopped, same) is None
    assert "seed=1 in the run, not here" in _refusal(stopped, ["optimizer.lr=0.001"])
    # a run that stopped before its first checkpoint holds nothing to keep: any run of the command starts there
    for status in ("interrupted", "failed", "running"):
        early = _folder(tmp_path / f"early_{status}", ["seed=1"], {"status": status, "overrides": ["seed=1"],
                                                                   "command": "train"},
                        checkpoint=False)
        for overrides in (["seed=1"], ["seed=2", "optimizer.lr=0.01"]):
            admission = RunDir(early).admit("train", overrides)
            assert admission.refusal is None and not admission.resume and "starts afresh" in admission.how
        assert "holds an `otm train` run" in RunDir(early).admit("filter", ["seed=1"]).refusal
    finished_early = _folder(tmp_path / "finished_early", ["seed=1"], {"status": "finished"}, checkpoint=False)
    assert "already holds a run" in _refusal(finished_early, ["seed=1"])
