"""`otm filter` as a user runs it (subprocess, temporary folder, tiny sizes), and the conditional
map against the closed-form posterior of a Euclidean linear-Gaussian model."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from conftest import run_otm, run_otm_in_process
from otm.filtering.conditional import ConditionalMap, joint_training_data
from otm.filtering.models import LinearGaussian
from otm.networks import Potential, VectorField
from otm.settings import OptimizerSettings
from otm.transport.trainer import Trainer

N = 200  # particles in the tiny runs
TINY = ["optimizer.iterations=20", "optimizer.log_every=5", f"filter.particles={N}", "data.n_train=256",
        "eval.repeats=2", "eval.every=10"]
TINY_EXACT = {"s1_static": ["model.exact.n_grid=500"],
              "se2_static": ["model.exact.nx=40", "model.exact.ntheta=90"],
              "so3_static": ["model.exact.n=5000"],
              "linear_gaussian": ["model.exact.n=5000"]}
SHAPES = {"s1_static": (), "se2_static": (3,), "so3_static": (3, 3), "linear_gaussian": (1,)}
OBS_DIM = {"s1_static": 1, "se2_static": 1, "so3_static": 4, "linear_gaussian": 1}
FIGURES = {"s1_static": ["setup.png", "posterior.png"], "se2_static": ["poses.png", "predictive.png"],
           "so3_static": ["posterior.png"], "linear_gaussian": ["posterior.png"]}
TINY_DYNAMIC = ["model=s1_dynamic", "filter.steps=2", "filter.simulations=2", "filter.particles=128",
                "filter.iterations_first=20", "optimizer.iterations=5", "optimizer.log_every=5"]


@pytest.mark.slow
@pytest.mark.parametrize("model", ["s1_static", "se2_static", "so3_static", "linear_gaussian"])
def test_static_filter_writes_every_output(workdir, model):
    run_dir = workdir / "run"
    run_otm(["filter", f"model={model}", *TINY, *TINY_EXACT[model], f"hydra.run.dir={run_dir}"], workdir)
    for f in ["checkpoint.pt", "posterior.npz", "metrics.json", "history.json", ".hydra/config.yaml",
              "filter.log", *FIGURES[model]]:
        assert (run_dir / f).is_file(), f
    z = np.load(run_dir / "posterior.npz")
    shape = SHAPES[model]
    for key in ["prior", "ot", "sir"]:
        assert z[key].shape == (N, *shape), key
        assert np.isfinite(z[key]).all(), key
    assert z["exact"].ndim == 1 + len(shape) and z["exact"].shape[1:] == shape
    assert z["exact_weights"].shape == z["exact"].shape[:1]
    assert z["exact_weights"].sum() == pytest.approx(1.0, abs=1e-9)
    assert z["y"].shape == (OBS_DIM[model],)
    if model in ("s1_static", "se2_static"):  # y: null -> a true state is drawn and observed
        assert z["x_true"].shape == shape
    else:
        assert "x_true" not in z
    m = json.loads((run_dir / "metrics.json").read_text())
    for key in ["ed_ot", "ed_sir", "ed_floor", "ed_ot_ratio", "ed_sir_ratio", "train_wall_time_s", "key_metric"]:
        assert np.isfinite(m[key]), key
    assert m["iterations"] == 20
    # circle posteriors: Kuiper's two-sample test against a large exact sample, the others have none
    if model == "s1_static":
        for k in ("ot", "sir"):
            assert 0.0 < m[f"kuiper_{k}"] <= 1.0 and 0.0 <= m[f"kuiper_p_{k}"] <= 1.0
    else:
        assert "kuiper_ot" not in m
    # the map is scored against the exact posterior during training (eval.every) and at the end
    st = m["stability"]
    assert st["ed_ot_ratio_final"] == pytest.approx(m["ed_ot_ratio"], rel=1e-6)
    assert st["ed_ot_ratio_best"] <= st["ed_ot_ratio_final"] and st["ed_final_over_best"] >= 1.0
    hist = json.loads((run_dir / "history.json").read_text())
    assert [h["iteration"] for h in hist["monitor"]] == [10, 20]
    if model in ("s1_static", "so3_static"):
        for k in ("ot", "sir", "exact"):
            masses = m["mode_mass"][k]
            assert len(masses) == 2 and 0.0 <= sum(masses) <= 1.0 + 1e-9
        # the exact posterior is symmetric between the two consistent states
        a, b = m["mode_mass"]["exact"]
        assert a == pytest.approx(b, abs=0.05) and a + b > 0.5
    if model == "so3_static":
        assert m["exact_ess"] > 100
        np.testing.assert_allclose(np.array(m["consistent_states"])[:, 1, 1], 2 ** -0.5, atol=1e-6)
    if model == "linear_gaussian":
        assert m["exact_mean"][0] == pytest.approx(0.8, abs=1e-9) and m["exact_cov"][0][0] == pytest.approx(0.2)


@pytest.mark.slow
def test_static_filter_resumes(workdir):
    run_dir = workdir / "run"
    run_otm(["filter", *TINY, *TINY_EXACT["s1_static"], f"hydra.run.dir={run_dir}"], workdir)
    proc = run_otm(["filter", f"resume={run_dir}", "optimizer.iterations=30"], workdir)
    assert "resumed from" in proc.stderr + proc.stdout + (run_dir / "filter.log").read_text()
    m = json.loads((run_dir / "metrics.json").read_text())
    assert m["iterations"] == 30


@pytest.mark.slow
def test_tempering_stages_reach_the_kalman_posterior_and_resume(workdir):
    """filter.stages=2 on R^1, X ~ N(0, 1), Y = X + W (W ~ N(0, 0.5^2)), y = 1: two maps, each for
    N(y; x, 2 * 0.5^2), end at the posterior N(0.8, 0.2). A forced re-evaluation restores both
    stages (the first from its stage file) and gives the same particles without training."""
    run_dir = workdir / "run"
    args = ["filter", "model=linear_gaussian", "filter.stages=2", "optimizer.iterations=400", "optimizer.log_every=100",
            "eval.every=200", "filter.particles=2000", "eval.repeats=2", "model.exact.n=20000"]
    run_otm([*args, f"hydra.run.dir={run_dir}"], workdir)
    m = json.loads((run_dir / "metrics.json").read_text())
    assert m["stages"] == 2 and m["iterations"] == 800
    assert (run_dir / "stage-1.pt").is_file() and (run_dir / "checkpoint.pt").is_file()
    ot = np.load(run_dir / "posterior.npz")["ot"][:, 0]
    assert ot.mean() == pytest.approx(0.8, abs=0.1) and ot.var() == pytest.approx(0.2, rel=0.3)
    # the monitor scores the last stage only, on the particles the first stage moved
    assert [h["iteration"] for h in json.loads((run_dir / "history.json").read_text())["monitor"]] == [200, 400]
    proc = run_otm(["filter", f"resume={run_dir}", "force=true"], workdir)
    assert "resumed stage 2/2" in proc.stderr + proc.stdout + (run_dir / "filter.log").read_text()
    np.testing.assert_array_equal(np.load(run_dir / "posterior.npz")["ot"][:, 0], ot)


@pytest.mark.slow
def test_localised_prior_map_reaches_the_kalman_posterior(workdir):
    """filter.localise=0.3 on R^1, X ~ N(0, 1), Y = X + W (W ~ N(0, 0.5^2)), y = 1: the map trained
    on pairs with a reading near y moves draws of that localised prior to the posterior N(0.8, 0.2)."""
    run_dir = workdir / "run"
    run_otm(["filter", "model=linear_gaussian", "filter.localise=0.3", "optimizer.iterations=800",
             "optimizer.log_every=100", "eval.every=400", "filter.particles=2000", "eval.repeats=2",
             "model.exact.n=20000", f"hydra.run.dir={run_dir}"], workdir)
    m = json.loads((run_dir / "metrics.json").read_text())
    z = np.load(run_dir / "posterior.npz")
    ot, source = z["ot"][:, 0], z["ot_source"][:, 0]
    assert ot.mean() == pytest.approx(0.8, abs=0.1) and ot.var() == pytest.approx(0.2, rel=0.3)
    # the localised prior lies between prior and posterior: its mean moved towards y, its spread wider than the posterior's
    assert 0.3 < source.mean() < 0.8 and 0.25 < source.var() < 1.0
    n_pairs = 10_000 + 2 * 2000   # data.n_train and eval.repeats sets of filter.particles
    assert n_pairs / 0.3 <= m["localise_simulations"] <= n_pairs / 0.3 + 8 * 100_000 + 200_000  # chunks, pilot
    assert m["ed_source_ratio"] > m["ed_ot_ratio"]


@pytest.mark.slow
def test_dynamic_filter_writes_every_output_and_resumes(workdir):
    run_dir = workdir / "dyn"
    run_otm(["filter", *TINY_DYNAMIC, "filter.simulations=1", f"hydra.run.dir={run_dir}"], workdir)
    first = json.loads((run_dir / "metrics.json").read_text())
    assert first["simulations"] == 1
    run_otm(["filter", f"resume={run_dir}", "filter.simulations=2"], workdir)
    for f in ["checkpoint.pt", "trajectories.npz", "metrics.json", "filter.log", "trajectories.png", "mse.png"]:
        assert (run_dir / f).is_file(), f
    m = json.loads((run_dir / "metrics.json").read_text())
    assert m["simulations"] == 2 and set(m["setups"]) == {"known", "unknown"}
    assert m["setups"]["known"]["u_assumed"] == m["u_true"] and m["setups"]["unknown"]["u_assumed"] == 0.0
    for setup in m["setups"].values():
        for k in ("ot", "enkf", "sir"):
            assert len(setup["mse"][k]) == 2 and all(np.isfinite(setup["mse"][k]))
            assert setup["mse_time_avg"][k] == pytest.approx(np.mean(setup["mse"][k]))
    z = np.load(run_dir / "trajectories.npz")
    for setup in ("known", "unknown"):
        assert z[f"{setup}_true"].shape == (3,) and z[f"{setup}_obs"].shape == (2,)
        for k in ("ot", "enkf", "sir"):
            assert z[f"{setup}_{k}"].shape == (3, 128)
            assert ((z[f"{setup}_{k}"] >= 0) & (z[f"{setup}_{k}"] < 2 * np.pi + 1e-6)).all()
            assert z[f"{setup}_mse_{k}"].shape == (2,)
        # all filters start from the same prior particles, on the same truth in both setups
        np.testing.assert_array_equal(z[f"{setup}_ot"][0], z[f"{setup}_sir"][0])
    np.testing.assert_array_equal(z["known_true"], z["unknown_true"])


def test_dynamic_cfg_job(workdir):
    cfg = run_otm(["filter", "--cfg", "job", "model=s1_dynamic"], workdir).stdout
    for text in ["name: s1_dynamic", "mode: dynamic", "u_true:", "u_assumed:", "known:", "unknown:",
                 "simulations: 10", "iterations_first:", "warm_start:", "process_std:"]:
        assert text in cfg, text
    assert "localise: 0.2" in cfg and "manifold:" not in cfg   # the model's recipe; the model picks its manifold


# one case per kind of check runs in `make test-fast` (a model's schema, Hydra's composition, the
# filter settings); `make test` runs them all; in-process (the CLI's main): test_device.py sends a
# filter start-up error through a subprocess
@pytest.mark.parametrize("args, key", [
    (["model=so3_static", "model.y=[1.0,0.0,0.0]"], "model.y"),
    pytest.param(["model.y=[1.0,2.0]"], "model.y", marks=pytest.mark.slow),
    (["manifold=se2"], "manifold"),
    pytest.param(["model.noise_std=0"], "model.noise_std", marks=pytest.mark.slow),
    pytest.param(["data.n_train=10"], "optimizer.batch_size", marks=pytest.mark.slow),
    pytest.param(["model=s1_dynamic", "model.y=[1.0]"], "model.y", marks=pytest.mark.slow),
    pytest.param(["filter.stages=0"], "filter.stages", marks=pytest.mark.slow),
    (["filter.localise=1.5"], "filter.localise"),
    pytest.param(["filter.stages=3", "filter.localise=0.5"], "filter.stages", marks=pytest.mark.slow),
    pytest.param(["model=s1_dynamic", "filter.localise=0"], "filter.localise", marks=pytest.mark.slow),
    pytest.param(["model=s1_dynamic", "filter.localise_side=0.7"], "filter.localise_side", marks=pytest.mark.slow),
])
def test_bad_config_exits_2_with_one_line(workdir, args, key):
    proc = run_otm_in_process(["filter", *args], workdir)
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("otm: error:")]
    assert len(lines) == 1 and key in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr


@pytest.mark.slow
def test_conditional_map_matches_kalman_posterior():
    """R^1, X ~ N(0, 1), Y = X + W, W ~ N(0, 0.5^2): posterior N(0.8 y, 0.2) for every y.

    1000 outer iterations of the paper's recipe (batch 64, 10 inner steps, lr 1e-3 cosine-decayed)
    on 10^4 joint samples take ~15 s on one core. Measured over seeds 0, 1 and 2 at y in {-1, 0, 1, 1.5}:
    |mean error| <= 0.06 and |variance error| <= 11 %; the tolerances below are 1.7x and 2.7x that.
    """
    torch.set_num_threads(1)
    model = LinearGaussian(noise_std=0.5)
    m = model.manifold
    torch.manual_seed(0)
    phi, field = Potential(m, cond_dim=1), VectorField(m, cond_dim=1)
    g = torch.Generator().manual_seed(0)
    data = joint_training_data(model, 10_000, g)
    trainer = Trainer(m, phi, field, OptimizerSettings(iterations=1000, phi_batch_size=64), seed=0)
    trainer.fit(data, progress=False)
    cmap = ConditionalMap.from_trainer(trainer)
    x = model.sample_prior(20_000, g)
    for y in (-1.0, 0.0, 1.0, 1.5):
        mean, cov = model.kalman_posterior(torch.tensor([y]))
        out = cmap.apply(x, torch.tensor([y])).double()
        assert float(out.mean()) == pytest.approx(float(mean[0]), abs=0.1), y
        assert float(out.var()) == pytest.approx(float(cov[0, 0]), rel=0.3), y


def test_observations_enter_standardised():
    """standardise_condition makes the network see (y - mean) / std; the scaling travels in the state dict."""
    model = LinearGaussian(noise_std=0.5)
    m = model.manifold
    torch.manual_seed(0)
    net = VectorField(m, cond_dim=1)
    x, y = torch.randn(50, 1), 3.0 + 0.2 * torch.randn(50, 1)
    before = net(x, (y - y.mean()) / y.std())
    net.standardise_condition(y)
    torch.testing.assert_close(net(x, y), before)
    copy = VectorField(m, cond_dim=1)
    copy.load_state_dict(net.state_dict())
    torch.testing.assert_close(copy(x, y), before)
    assert "cond_shift" not in VectorField(m).state_dict()  # unconditional nets are unchanged
