"""`device=auto|cpu|cuda`: a missing GPU fails at start-up in one line; auto falls back to the CPU."""

from __future__ import annotations

import json

import pytest
import torch

from conftest import TINY, run_otm
from otm.settings import ConfigError, resolve_device

no_gpu = pytest.mark.skipif(torch.cuda.is_available(), reason="checks the machine without a GPU")


def test_resolve_device(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert resolve_device("cpu") == "cpu" and resolve_device("auto") == "cpu"
    with pytest.raises(ConfigError, match=r"^device=cuda: torch.cuda.is_available\(\) is False .*device=cpu or "
                                          r"device=auto$"):
        resolve_device("cuda")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert resolve_device("auto") == "cuda" and resolve_device("cuda") == "cuda" and resolve_device("cpu") == "cpu"
    for bad in ("gpu", "CUDA", None, 0):
        with pytest.raises(ConfigError, match=r"allowed: auto, cpu, cuda"):
            resolve_device(bad)


@no_gpu
@pytest.mark.parametrize("command", ["train", "filter"])
def test_cuda_without_gpu_fails_at_start_up_in_one_line(workdir, command):
    run_dir = workdir / "run"
    proc = run_otm([command, "device=cuda", f"hydra.run.dir={run_dir}"], workdir, check=False)
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip() and "it/s" not in ln]
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    assert lines[0].startswith("otm: error: device=cuda: torch.cuda.is_available() is False")
    assert "device=cpu" in lines[0] and "device=auto" in lines[0]
    assert not (run_dir / "checkpoint.pt").exists()  # nothing trained


def test_unknown_device_names_the_allowed_values(workdir):
    proc = run_otm(["train", "device=gpu"], workdir, check=False)
    assert proc.returncode == 2 and "otm: error: device='gpu': allowed: auto, cpu, cuda" in proc.stderr


@no_gpu
@pytest.mark.slow
def test_auto_falls_back_to_cpu_and_resumes_a_checkpoint_from_another_device(workdir):
    run_dir = workdir / "run"
    proc = run_otm(["train", *TINY, "device=auto", f"hydra.run.dir={run_dir}"], workdir)
    assert "device=auto: using cpu (torch.cuda.is_available() is False)" in proc.stdout
    assert json.loads((run_dir / "metrics.json").read_text())["iterations"] == 20

    # a checkpoint written on a GPU holds CUDA's 16-byte Philox generator state (the tensors load with
    # map_location): make this one look so, and resume it on the CPU for 10 more iterations
    ckpt = run_dir / "checkpoint.pt"
    state = torch.load(ckpt, weights_only=True)
    state["trainer"]["generator"] = torch.zeros(16, dtype=torch.uint8)
    torch.save(state, ckpt)
    proc = run_otm(["train", f"resume={run_dir}", "optimizer.iterations=30", "device=auto"], workdir)
    assert "checkpoint written on another device type" in proc.stdout
    assert json.loads((run_dir / "metrics.json").read_text())["iterations"] == 30
