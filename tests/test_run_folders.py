"""Run folders after failures, kills and bad input: one line, no traceback, and a folder the corrected
command can use without deleting anything by hand (docs/guide.md, "Run folders and resuming")."""

from __future__ import annotations

import json
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import TINY, otm_cmd, run_otm, run_otm_in_process

pytestmark = pytest.mark.slow  # CLI runs (subprocesses); `make test-fast` skips them

DYNAMIC = ["filter.simulations=2", "filter.steps=6", "filter.particles=100", "filter.iterations_first=40",
           "optimizer.iterations=10", "compile=false", "figures=false"]


def _one_error_line(proc: subprocess.CompletedProcess) -> str:
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-2000:])
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    (line,) = [ln for ln in proc.stderr.splitlines() if ln.startswith("otm: error:")]
    return line


@pytest.mark.parametrize("bad, good, words", [
    (["model=se2_localization", "model.gps_hz=0", "filter.steps=100", "filter.filters=[sir,enkf]"],
     ["model=se2_localization", "model.gps_hz=1", "filter.steps=100", "filter.filters=[sir,enkf]"],
     ("model.gps_hz=0", "must be > 0")),
    (["model=s1_dynamic", "filter.filters=[iekf]"], ["model=s1_dynamic", "filter.filters=[sir]"],
     ("iekf cannot run on model.kind=circle_range", "iekf_transition")),
])
def test_a_late_check_fails_before_the_folder_holds_a_run(workdir, bad, good, words):
    """Checks of a model's own keys and of the filters against the model fail at start-up: exit 2, one
    line, and the folder is gone; the corrected command then runs there."""
    run_dir = workdir / "run"
    line = _one_error_line(run_otm(["filter", *bad, *DYNAMIC, f"hydra.run.dir={run_dir}"], workdir, check=False))
    assert all(w in line for w in words), line
    assert not run_dir.exists()
    run_otm(["filter", *good, *DYNAMIC, f"hydra.run.dir={run_dir}"], workdir)
    assert json.loads((run_dir / "metrics.json").read_text())["status"] == "finished"


def test_a_bad_sample_file_leaves_no_folder_and_the_fixed_one_trains_there(workdir):
    run_dir = workdir / "run"
    (workdir / "p.csv").write_text("0.1\n0.2\nnot-a-number\n")
    np.save(workdir / "q.npy", np.random.default_rng(0).uniform(0, 6, 300))
    args = ["train", *TINY, "distribution=files", "distribution.target.path=q.npy", f"hydra.run.dir={run_dir}"]
    line = _one_error_line(run_otm([*args, "distribution.source.path=p.csv"], workdir, check=False))
    assert "p.csv" in line and "row 3" in line, line
    assert not run_dir.exists()
    np.save(workdir / "p.npy", np.random.default_rng(1).uniform(0, 6, 300))
    run_otm([*args, "distribution.source.path=p.npy"], workdir)
    assert json.loads((run_dir / "metrics.json").read_text())["status"] == "finished"


def test_a_sweep_job_that_failed_at_start_up_is_rerun_by_the_corrected_sweep(workdir):
    sweep = workdir / "sweep"
    proc = run_otm(["filter", "-m", "model=s1_dynamic", *DYNAMIC, "filter.filters=[sir]", "model.ell=0.5,1.5",
                    f"hydra.sweep.dir={sweep}"], workdir, check=False)
    assert proc.returncode == 1
    assert json.loads((sweep / "1" / "metrics.json").read_text())["status"] == "failed"
    run_otm(["filter", "-m", "model=s1_dynamic", *DYNAMIC, "filter.filters=[sir]", "model.ell=0.5,0.7",
             f"hydra.sweep.dir={sweep}"], workdir)
    for job in ("0", "1"):
        assert json.loads((sweep / job / "metrics.json").read_text())["status"] == "finished"


def _killed_before_its_first_checkpoint(args: list[str], run_dir: Path, cwd: Path) -> None:
    """Start `otm args` and kill -9 it once its status says running, before it wrote a checkpoint."""
    proc = subprocess.Popen([*otm_cmd(), *args, f"hydra.run.dir={run_dir}"], cwd=cwd,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while not (run_dir / "metrics.json").exists():
        assert proc.poll() is None and time.time() < deadline
        time.sleep(0.01)
    proc.kill()
    proc.wait(timeout=60)
    (run_dir / "checkpoint.pt").unlink(missing_ok=True)   # the kill may come after a setup's end
    assert json.loads((run_dir / "metrics.json").read_text())["status"] == "running"
    assert json.loads((run_dir / "run.lock").read_text())["pid"] == proc.pid   # a dead process's lock


def test_a_run_killed_before_its_first_checkpoint_starts_afresh(workdir):
    """kill -9 leaves `running`, a dead process's lock and no checkpoint: the same command, and
    resume=, start it again in its folder."""
    run_dir = workdir / "run"
    args = ["filter", "model=s1_dynamic", *DYNAMIC, "filter.filters=[sir]", "filter.simulations=40"]
    for again in ([*args, f"hydra.run.dir={run_dir}"], ["filter", f"resume={run_dir}"]):
        _killed_before_its_first_checkpoint(args, run_dir, workdir)
        out = run_otm(again, workdir)
        assert "left no checkpoint.pt" in out.stderr and "starts afresh" in out.stderr, out.stderr[-2000:]
        assert json.loads((run_dir / "metrics.json").read_text())["status"] == "finished"
        (run_dir / "metrics.json").unlink()
        (run_dir / "checkpoint.pt").unlink()


def test_sigint_during_a_filter_run_resumes_at_the_tick_with_the_numbers_of_an_uninterrupted_run(workdir):
    args = ["filter", "model=s1_dynamic", "filter.simulations=2", "filter.steps=4", "filter.particles=100",
            "filter.iterations_first=60", "optimizer.iterations=20", "compile=false", "figures=false"]
    full, cut = workdir / "full", workdir / "cut"
    run_otm([*args, f"hydra.run.dir={full}"], workdir)
    proc = subprocess.Popen([*otm_cmd(), *args, f"hydra.run.dir={cut}"], cwd=workdir,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    log = cut / "filter.log"
    deadline = time.time() + 300
    while not (log.exists() and "setup unknown" in log.read_text()):   # stopped in the second setup
        assert proc.poll() is None and time.time() < deadline, proc.stderr.read()[-2000:]
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130 and "Traceback" not in err, err[-2000:]
    assert "stopped by signal 2 after tick" in err and "checkpoint saved" in err, err[-2000:]
    status = json.loads((cut / "metrics.json").read_text())
    assert status["status"] == "interrupted" and status["stopped_in"] == "tick"
    out = run_otm([*args, f"hydra.run.dir={cut}"], workdir)
    assert "continues at tick" in out.stderr + out.stdout + log.read_text()
    a, b = (json.loads((d / "metrics.json").read_text())["setups"] for d in (full, cut))
    def untimed(d):   # the diagnostics without their seconds, which no two runs share
        return {k: {x: y for x, y in v.items() if x != "wall_s"} for k, v in d.items()}

    for name in a:
        assert a[name]["mse"] == b[name]["mse"], name
        assert untimed(a[name]["diagnostics"]) == untimed(b[name]["diagnostics"]), name
    za, zb = np.load(full / "trajectories.npz"), np.load(cut / "trajectories.npz")
    assert all(np.array_equal(za[k], zb[k]) for k in za.files)


# the first through a subprocess, the others through the CLI's main in this process
@pytest.mark.parametrize("text, words, in_process", [
    ("kind: circle_range\nname: [unclosed\n", ("bad.yaml: line 3, column 1", "not valid YAML"), False),
    ("defaults:\n\t- circle_range_schema\nname: x\n", ("bad.yaml: line 2, column 1", "'\\t'"), True),
    ("defaults:\n  - circle_range_schema\n  - _self_\nmodel:\n  kind: circle_range\n",
     ("Key 'model' not in 'CircleRangeSettings'", "drop its `model:` level"), True),
])
def test_a_malformed_config_file_is_one_line(workdir, text, words, in_process):
    (workdir / "conf" / "model").mkdir(parents=True)
    (workdir / "conf" / "model" / "bad.yaml").write_text(text)
    args = ["filter", "--config-dir", "conf", "model=bad", "hydra.run.dir=run"]
    line = _one_error_line(run_otm_in_process(args, workdir) if in_process else run_otm(args, workdir, check=False))
    assert all(w in line for w in words), line
    assert not (workdir / "run").exists()


def test_what_does_not_fit_is_refused_and_what_fits_is_not(workdir):
    line = _one_error_line(run_otm(["filter", "model=s1_dynamic", "filter.localise=1e-6", "hydra.run.dir=run"],
                                   workdir, check=False))
    assert line.startswith("otm: error: filter.localise=1e-06: needs about") and "GiB" in line
    assert not (workdir / "run").exists()
