"""User sample files (`distribution=files`): good files train, bad rows are refused with file, row and reason."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from conftest import TINY, run_otm, run_otm_in_process
from otm.distributions import SampleFileError, load_samples
from otm.manifolds import SE2, SO3, Circle
from otm.manifolds.so3 import random_rotations


def _angles(n, seed):
    return np.random.default_rng(seed).uniform(0, 2 * math.pi, n)


@pytest.mark.slow
def test_good_files_train(workdir):
    np.save(workdir / "p.npy", _angles(300, 0))
    np.savetxt(workdir / "q.csv", (_angles(300, 1) * 0.5)[:, None], delimiter=",")
    run_dir = workdir / "run"
    run_otm(["train", "distribution=files", "distribution.source.path=p.npy", "distribution.target.path=q.csv",
             *TINY, f"hydra.run.dir={run_dir}"], workdir)
    m = json.loads((run_dir / "metrics.json").read_text())
    assert np.isfinite(m["ed_forward_ratio"]) and m["cost_exact"] > 0
    assert m["evaluated_on"] == "held-out rows"
    s = np.load(run_dir / "samples.npz")
    # draws resample the file's rows
    assert np.isin(s["target"], np.loadtxt(workdir / "q.csv", delimiter=",").astype(np.float32)).all()


def test_files_set_rows_aside_from_training(tmp_path):
    """data.held_out: training resamples one part of a file's rows, the evaluation another; 0 shares them."""
    from omegaconf import OmegaConf

    from otm.settings import TrainConfig
    from otm.transport.pipeline import TransportSetup

    np.save(tmp_path / "p.npy", _angles(500, 0))
    np.save(tmp_path / "q.npy", _angles(400, 1) * 0.5)
    files = {"source": {"kind": "samples", "path": str(tmp_path / "p.npy")},
             "target": {"kind": "samples", "path": str(tmp_path / "q.npy")}}
    for share in (0.2, 0.0):
        cfg = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(TrainConfig), {
            "distribution": files, "data": {"n_train": 2000, "held_out": share}}))
        setup = TransportSetup(cfg.check())
        trainer, data = setup.build()
        for train_part, held_part, drawn, n in ((setup.train_source, setup.source, data.p, 500),
                                                (setup.train_target, setup.target, data.q, 400)):
            train_rows, held_rows = set(train_part.points.tolist()), set(held_part.points.tolist())
            assert set(drawn.tolist()) <= train_rows
            if share:
                assert not train_rows & held_rows and len(train_rows | held_rows) == n
                assert len(held_rows) == round(share * n)
            else:
                assert train_rows == held_rows
        assert setup.evaluated_on() == ("held-out rows" if share else "the training rows")


@pytest.mark.parametrize("content, row, reason", [
    ("0.1\n0.2\nabc\n0.4\n", 3, "'abc' is not a number"),
    ("0.1\n0.2\n0.3\n7.5\n", 4, "outside [0, 2pi)"),
    ("0.1\n0.2\nnan\n", 3, "non-finite"),
    ("0.1\n0.2,0.3\n", 2, "2 values, the first row has 1"),
])
@pytest.mark.slow
def test_bad_csv_row_is_refused_with_file_and_row(workdir, content, row, reason):
    (workdir / "bad.csv").write_text(content)
    np.save(workdir / "q.npy", _angles(50, 2))
    # through the CLI's main in this process (test_bad_inputs.py sends a bad file through a subprocess)
    proc = run_otm_in_process(["train", "distribution=files", "distribution.source.path=bad.csv",
                               "distribution.target.path=q.npy", *TINY, f"hydra.run.dir={workdir / 'run'}"], workdir)
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("otm: error:")]
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    assert "distribution.source.path" in lines[0] and "bad.csv" in lines[0]
    assert f"row {row}" in lines[0] and reason in lines[0]


def test_load_samples_checks_shape_rotations_and_headings(tmp_path):
    r = random_rotations(20, torch.Generator().manual_seed(0)).double().numpy()
    np.save(tmp_path / "r.npy", r)
    assert load_samples(SO3(), tmp_path / "r.npy").shape == (20, 3, 3)
    np.savetxt(tmp_path / "r.csv", r.reshape(20, 9), delimiter=",")  # 9 entries per row also work
    assert torch.allclose(load_samples(SO3(), tmp_path / "r.csv").double(), torch.from_numpy(r), atol=1e-6)
    r[6] *= 1.01
    np.save(tmp_path / "bad.npy", r)
    with pytest.raises(SampleFileError, match=r"bad.npy: row 7: not a rotation"):
        load_samples(SO3(), tmp_path / "bad.npy")
    poses = np.column_stack([np.zeros(5), np.zeros(5), [0.1, 0.2, -0.3, 0.4, 0.5]])
    np.savez(tmp_path / "poses.npz", samples=poses)
    with pytest.raises(SampleFileError, match=r"row 3: headings outside"):
        load_samples(SE2(), tmp_path / "poses.npz")
    with pytest.raises(SampleFileError, match="each row must hold 3"):
        load_samples(SE2(), tmp_path / "r.npy")
    with pytest.raises(SampleFileError, match="no such file"):
        load_samples(Circle(), tmp_path / "missing.npy")
    (tmp_path / "x.txt").write_text("1\n2\n")
    with pytest.raises(SampleFileError, match="unsupported file type"):
        load_samples(Circle(), tmp_path / "x.txt")
