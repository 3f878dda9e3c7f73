"""Bad inputs give one `otm: error:` line and exit code 2 (CLI), or a ValueError naming the argument (API):
damaged sample files, non-finite or impossible filter observations, empty point sets, wrong-length observations."""

from __future__ import annotations

import json
import math
import re
import zipfile

import numpy as np
import pytest
import torch

from conftest import TINY, run_otm, run_otm_in_process
from otm import fit_conditional, fit_transport, manifolds
from otm.distributions import SampleFileError, load_samples
from otm.filtering.models import CircleRangeSensor, LinearGaussian, PoseRangeSensor, RotationSensor
from otm.filtering.setup import check_observation
from otm.settings import ConfigError

FILTER_TINY = ["optimizer.iterations=20", "optimizer.log_every=5", "filter.particles=200", "data.n_train=256",
               "eval.repeats=2", "eval.every=10", "model.exact.n_grid=500"]


def _one_error_line(proc) -> str:
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr, proc.stderr[-2000:]
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("otm: error:")]
    assert len(lines) == 1, proc.stderr[-2000:]
    return lines[0]


# ---- sample files -----------------------------------------------------------------------

def _angles(n, seed=0):
    return np.random.default_rng(seed).uniform(0, 2 * math.pi, n)


def _empty_npy(d):
    (d / "bad.npy").write_bytes(b"")
    return "bad.npy"


def _binary_csv(d):
    (d / "bad.csv").write_bytes(bytes(range(256)) * 4)
    return "bad.csv"


def _directory(d):
    (d / "bad.npy").mkdir()
    return "bad.npy"


def _pickled(d):
    np.save(d / "bad.npy", np.array([{"a": 1}, 2.0], dtype=object), allow_pickle=True)
    return "bad.npy"


def _truncated_npz(d):
    np.savez(d / "good.npz", samples=_angles(100))
    data = (d / "good.npz").read_bytes()
    (d / "bad.npz").write_bytes(data[: len(data) // 2])
    return "bad.npz"


def _damaged_npz(d):  # the zip directory intact, a member's bytes flipped: a CRC error on reading
    np.savez(d / "good.npz", samples=_angles(100))
    data = bytearray((d / "good.npz").read_bytes())
    data[200] ^= 0xFF
    (d / "bad.npz").write_bytes(bytes(data))
    return "bad.npz"


def _not_npy(d):
    (d / "bad.npy").write_text("0.1\n0.2\n")
    return "bad.npy"


def _empty_npz_archive(d):
    np.savez(d / "bad.npz")
    return "bad.npz"


BAD_FILES = [(_empty_npy, "empty file (0 bytes)"), (_binary_csv, "not a text file"),
             (_directory, "is a directory"), (_pickled, "pickled object array"),
             (_truncated_npz, "truncated or damaged"), (_damaged_npz, "truncated or damaged"),
             (_not_npy, "not a NumPy .npy file"), (_empty_npz_archive, "holds no arrays")]


@pytest.mark.parametrize("make, reason", BAD_FILES, ids=[f.__name__.strip("_") for f, _ in BAD_FILES])
def test_bad_sample_file_is_a_sample_file_error(tmp_path, make, reason):
    name = make(tmp_path)
    with pytest.raises(SampleFileError, match=re.escape(reason)) as e:
        load_samples(manifolds.Circle(), tmp_path / name)
    assert name in str(e.value)


# the CLI's handling is the same for every kind of bad file (the in-process test above covers each):
# `make test-fast` runs the first through the CLI (a subprocess), `make test` the other four too, through
# the CLI's main in this process
CLI_BAD_FILES = [pytest.param(f, r, i > 0, id=f.__name__.strip("_"), marks=() if i == 0 else pytest.mark.slow)
                 for i, (f, r) in enumerate(BAD_FILES[:5])]


def _otm(args: list[str], cwd, in_process: bool):
    return run_otm_in_process(args, cwd) if in_process else run_otm(args, cwd, check=False)


@pytest.mark.parametrize("make, reason, in_process", CLI_BAD_FILES)
def test_bad_sample_file_cli_one_line(workdir, make, reason, in_process):
    name = make(workdir)
    np.save(workdir / "q.npy", _angles(50, 1))
    proc = _otm(["train", "distribution=files", f"distribution.source.path={name}",
                 "distribution.target.path=q.npy", *TINY, f"hydra.run.dir={workdir / 'run'}"], workdir, in_process)
    line = _one_error_line(proc)
    assert "distribution.source.path" in line and name in line and reason in line, line


def test_zip_member_errors_are_caught(tmp_path):
    """Any zip failure (not only a missing directory) is a SampleFileError."""
    with zipfile.ZipFile(tmp_path / "z.npz", "w") as z:
        z.writestr("samples.npy", b"\x93NUMPY garbage")
    with pytest.raises(SampleFileError, match="z.npz"):
        load_samples(manifolds.Circle(), tmp_path / "z.npz")


# ---- filter observations ----------------------------------------------------------------

@pytest.mark.parametrize("y, reason, in_process", [
    ("[nan]", "must be finite numbers", False),
    pytest.param("[inf]", "must be finite numbers", True, marks=pytest.mark.slow),
    ("[1e6]", "no state of the prior makes this reading likely", True)])
def test_bad_observation_cli_one_line(workdir, y, reason, in_process):
    proc = _otm(["filter", f"model.y={y}", *FILTER_TINY, f"hydra.run.dir={workdir / 'run'}"], workdir, in_process)
    line = _one_error_line(proc)
    assert "model.y=" in line and reason in line, line
    assert not (workdir / "run" / "checkpoint.pt").exists()  # refused before training


MODELS = {"s1": CircleRangeSensor(), "se2": PoseRangeSensor(), "so3": RotationSensor(),
          "linear_gaussian": LinearGaussian(m0=[0.0, 1.0], P0=[[1.0, 0.3], [0.3, 2.0]], H=[[1.0, 0.0], [1.0, 1.0]],
                                            noise_std=0.5)}


@pytest.mark.parametrize("name", list(MODELS))
def test_check_observation_every_model(name):
    model = MODELS[name]
    prior = model.sample_prior(500, torch.Generator().manual_seed(0))
    g = torch.Generator().manual_seed(1)
    y_ok = model.observe(model.sample_prior(1, g), g)[0]
    out = check_observation(model, y_ok, prior, torch.Generator().manual_seed(2))
    assert math.isfinite(out["observation_log_evidence"])
    assert 0.0 <= out["observation_evidence_quantile"] <= 1.0
    lo, _, hi = out["observation_simulated_log_evidence"]
    assert lo <= hi
    y_bad = torch.full((model.obs_dim,), 1e6)
    with pytest.raises(ConfigError, match=r"^model\.y=\[1000000\.0.*\]: no state of the prior .*log-evidence -"):
        check_observation(model, y_bad, prior, torch.Generator().manual_seed(2))
    # a simulated reading (model.y null) is only warned about, never refused
    assert check_observation(model, y_bad, prior, refuse=False)["observation_evidence_quantile"] == 0.0


def test_check_observation_warns_within_the_margin(caplog):
    """S1, ell 0.5: h <= 1.5; y = 2.0 is 5 noise stds beyond: unlikely, but not refused."""
    model = CircleRangeSensor()
    prior = model.sample_prior(1000, torch.Generator().manual_seed(0))
    with caplog.at_level("WARNING", logger="otm.filtering.setup"):
        out = check_observation(model, torch.tensor([2.0]), prior)
    assert out["observation_evidence_quantile"] == 0.0
    assert "unlikely reading" in caplog.text


@pytest.mark.slow
def test_normal_observation_runs_and_records_evidence(workdir):
    run_dir = workdir / "run"
    run_otm(["filter", *FILTER_TINY, f"hydra.run.dir={run_dir}"], workdir)  # model.y null: drawn and observed
    m = json.loads((run_dir / "metrics.json").read_text())
    assert math.isfinite(m["observation_log_evidence"])
    assert 0.0 <= m["observation_evidence_quantile"] <= 1.0


# ---- Python API -------------------------------------------------------------------------

def test_empty_point_sets_are_refused():
    q = _angles(50)
    with pytest.raises(ValueError, match=r"^source: no points \(got shape \(0,\)\)"):
        fit_transport(manifolds.Circle(), np.zeros(0), q, iterations=2, progress=False)
    with pytest.raises(ValueError, match=r"^target: 1 point\(s\) \(got shape \(1,\)\); need at least 2"):
        fit_transport(manifolds.Circle(), q, q[:1], iterations=2, progress=False)
    with pytest.raises(ValueError, match=r"^x_samples: no points \(got shape \(0, 3, 3\)\)"):
        fit_conditional(manifolds.SO3(), np.zeros((0, 3, 3)), np.zeros((0, 4)), iterations=2, progress=False)


@pytest.mark.parametrize("y, match", [
    (np.zeros((400, 2, 2)), r"^y_samples: expected shape \(400,\) or \(400, m\).*got shape \(400, 2, 2\)"),
    (np.zeros((400, 0)), r"^y_samples: expected shape .*got shape \(400, 0\)"),
    (np.float64(1.0), r"^y_samples: expected shape .*got shape \(\)"),
    (np.zeros((0, 2)), r"^y_samples: 0 observations for 400 points"),
])
def test_bad_y_samples_are_refused(y, match):
    with pytest.raises(ValueError, match=match):
        fit_conditional(manifolds.Circle(), _angles(400), y, iterations=2, progress=False)


@pytest.fixture(scope="module")
def conditional_fits():
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 2 * np.pi, 300)
    y1 = np.cos(x) + 0.1 * rng.normal(size=300)
    y2 = np.stack([np.cos(x), np.sin(x)], -1) + 0.1 * rng.normal(size=(300, 2))
    return {m: fit_conditional(manifolds.Circle(), x, y, iterations=2, progress=False) for m, y in ((1, y1), (2, y2))}


@pytest.mark.parametrize("obs_dim, y, match", [
    (1, [0.1, 0.2, 0.3], r"^y_obs: 3 observations for 50 points \(give one, or one per point; obs_dim=1\)"),
    (2, [0.1, 0.2, 0.3], r"^y_obs: 3 number\(s\) of shape \(3,\), but this map's observations have obs_dim=2"),
    (2, np.zeros((50, 3)), r"^y_obs: 150 number\(s\) of shape \(50, 3\).*obs_dim=2"),
    (2, [], r"^y_obs: 0 number\(s\)"),
    (1, [float("nan")], r"^y_obs: non-finite value"),
])
def test_wrong_observation_for_the_map(conditional_fits, obs_dim, y, match):
    c = conditional_fits[obs_dim]
    assert c.obs_dim == obs_dim
    prior = _angles(50, 3)
    with pytest.raises(ValueError, match=match):
        c.sample_posterior(prior, y)
    with pytest.raises(ValueError, match=match.replace("y_obs", "y")):
        c.apply(prior, y)
    good = [0.5] * obs_dim
    assert c.sample_posterior(prior, good).shape == (50,)
