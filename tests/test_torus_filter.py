"""The torus T^d filtering family and its exact product grid filter."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest
import torch

from conftest import run_otm_in_process
from otm.filtering import make_filters, run_filters
from otm.filtering.reference_posteriors import grid_posterior_s1
from otm.filtering.grid import ProductGridFilter
from otm.filtering.models import CircleRangeSensor, TorusRangeSensor, wrapped_normal_log_density
from otm.manifolds.circle import TWO_PI

G = torch.Generator


def test_wrapped_normal_density_integrates_to_one_and_wraps():
    x = torch.arange(4096, dtype=torch.float64) * (TWO_PI / 4096)
    for mean, std in ((0.1, 0.1), (3.0, 1.5), (-2.0, 0.3)):
        p = wrapped_normal_log_density(x, torch.tensor(mean, dtype=torch.float64), std).exp()
        assert abs(float(p.sum() * TWO_PI / 4096) - 1.0) < 1e-9
        shifted = wrapped_normal_log_density(x, torch.tensor(mean + TWO_PI, dtype=torch.float64), std)
        torch.testing.assert_close(shifted.exp(), p)


def test_one_grid_update_is_the_static_grid_posterior():
    model = CircleRangeSensor(ell=0.5)
    y = torch.tensor([[1.2]])
    f = ProductGridFilter(n_grid=1024)
    sim = model.simulate(1, 1, G().manual_seed(0))
    f.start(model, sim, G().manual_seed(0))
    f.update(y)
    pts, w = grid_posterior_s1(model, y[0], 1024)
    order = torch.argsort(pts)
    torch.testing.assert_close(f.p[0, 0], w.double()[order], rtol=1e-6, atol=1e-12)


def test_the_grid_prediction_moves_the_mean_by_u_and_spreads_by_the_process_noise():
    model = TorusRangeSensor(dim=3, process_std=0.1)
    sim = model.simulate(2, 1, G().manual_seed(0))
    f = ProductGridFilter(n_grid=2048)
    f.start(model, sim, G().manual_seed(0))
    # a point mass at 1.0 in every angle, then one step with u = 0.3: WN(1.3, 0.1^2)
    f.p = torch.zeros_like(f.p)
    f.p[..., int(round(1.0 / (TWO_PI / 2048)))] = 1.0
    start = float(f.angles[int(round(1.0 / (TWO_PI / 2048)))])
    f.predict(torch.full((2, 1), 0.3))
    mean = (f.p * f.angles).sum(-1)
    var = (f.p * (f.angles - mean[..., None]) ** 2).sum(-1)
    torch.testing.assert_close(mean, torch.full((2, 3), start + 0.3, dtype=torch.float64), rtol=0, atol=1e-6)
    torch.testing.assert_close(var, torch.full((2, 3), 0.01, dtype=torch.float64), rtol=2e-3, atol=0)


def test_at_d_1_the_torus_model_simulates_the_s1_example():
    a = TorusRangeSensor(dim=1, u_true=0.1).simulate(3, 6, G().manual_seed(5))
    b = CircleRangeSensor(ell=0.5, u_true=0.1).simulate(3, 6, G().manual_seed(5))
    torch.testing.assert_close(a.truth[..., 0], b.truth)
    torch.testing.assert_close(a.observations, b.observations)


@pytest.mark.slow
def test_the_exact_filter_is_the_floor_and_sir_with_many_particles_reaches_it():
    # d = 2: SIR with 4000 particles is close to exact; the exact filter's MSE is the lowest
    model = TorusRangeSensor(dim=2)
    sim = model.simulate(8, 6, G().manual_seed(1))
    filters = {**make_filters(["sir"], particles=4000), "exact": ProductGridFilter(n_grid=1024, draws=20000)}
    out = run_filters(model, sim, filters, reference="exact", reference_ticks=[1, 6])
    gap = (out.sq_errors["sir"]["f"].sqrt() - out.sq_errors["exact"]["f"].sqrt()).abs()
    err = out.sq_errors["exact"]["f"].sqrt()
    assert float(gap.mean()) < 0.15 * float(err.mean()) + 2e-3, (gap.mean(), err.mean())
    # energy distances to exact draws: SIR's resampled particles (duplicates) sit above the floor, far
    # below where the prior's uniform particles would be
    ratio = {t: float(out.reference_ed["sir"][t].mean() / out.reference_floor["sir"][t].mean()) for t in (1, 6)}
    assert all(0.3 < r < 40.0 for r in ratio.values()), ratio
    ref = filters["exact"]
    uniform = model.manifold.embed(model.sample_prior(4000, G().manual_seed(3)).double())[None].expand(8, -1, -1)
    exact = model.manifold.embed(ref.posterior_draws(4000).double())
    from otm.metrics import energy_distances
    prior_ratio = float(energy_distances(uniform, exact).mean() / out.reference_floor["sir"][6].mean())
    assert prior_ratio > 50 * ratio[6], (prior_ratio, ratio)


def test_a_model_without_grid_hooks_is_refused_by_the_exact_filter():
    from otm.filtering.models import SE2Localization

    model = SE2Localization()
    sim = model.simulate(1, 200, G().manual_seed(0))
    with pytest.raises(ValueError, match="filter exact: the exact grid filter needs a state of independent angles"):
        run_filters(model, sim, {"exact": ProductGridFilter()})


@pytest.mark.slow
def test_otm_filter_runs_the_torus_model_and_writes_the_reference_metrics(tmp_path):
    run = tmp_path / "run"
    cmd = [sys.executable, "-m", "otm", "filter", "model=torus_dynamic", "model.dim=3", "filter.simulations=2",
           "filter.steps=5", "filter.particles=100", "filter.iterations_first=20", "optimizer.iterations=5",
           "filter.ed_ticks=[1,5,9]", "figures=false", f"hydra.run.dir={run}"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    m = json.loads((run / "metrics.json").read_text())
    s = m["setups"]["default"]
    assert set(s["mse_time_avg"]) == {"ot", "sir", "enkf", "exact"}
    assert set(s["excess_mse_time_avg"]) == {"ot", "sir", "enkf"}
    assert set(s["ed_over_floor"]["ot"]) == {"1", "5"}                  # tick 9 is past the 5 steps
    assert all(v > 0 for v in s["ed_floor"]["sir"].values())
    assert len(s["diagnostics"]["sir"]["ess"]) == 5
    # a bad dimension is refused at start-up, naming the key (through the CLI's main, in this process)
    bad = run_otm_in_process(["filter", "model=torus_dynamic", "model.dim=0", "hydra.run.dir=bad"], tmp_path)
    assert bad.returncode == 2 and "model.dim=0" in bad.stderr
    grid = run_otm_in_process(["filter", "model=torus_dynamic", "model.exact.n_grid=1", "hydra.run.dir=bad2"],
                              tmp_path)
    assert grid.returncode == 2 and "model.exact.n_grid=1: must be >= 2" in grid.stderr
    assert not math.isnan(s["mse_time_avg"]["exact"])
    # coupled angles: the recipe's reference is the path-Gibbs SMC (no product filter is exact), as the user runs it
    coupled = tmp_path / "coupled"
    proc = subprocess.run([*cmd[:5], "model.dim=2", "model.coupling=0.3", "filter.reference_chains=200",
                           *cmd[6:-1], f"hydra.run.dir={coupled}"], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    c = json.loads((coupled / "metrics.json").read_text())["setups"]["default"]
    assert set(c["mse_time_avg"]) == {"ot", "sir", "enkf", "gibbs_reference"}
    assert set(c["ed_over_floor"]["ot"]) == {"1", "5"} and "gibbs_reference" not in c["ed_over_floor"]
    # a rerun with other filters on the same simulations replays the reference's record instead of running it
    assert (coupled / "reference.pt").is_file()
    replayed = tmp_path / "replayed"
    proc = subprocess.run([*cmd[:5], "model.dim=2", "model.coupling=0.3", "filter.reference_chains=200",
                           *cmd[6:-1], "filter.filters=[enkf,gibbs_reference]", f"filter.reference_from={coupled}",
                           f"hydra.run.dir={replayed}"], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    r = json.loads((replayed / "metrics.json").read_text())["setups"]["default"]
    assert r["ed_over_floor"]["enkf"] == c["ed_over_floor"]["enkf"]       # the same draws scored the same way
    assert r["rmse"]["gibbs_reference"] == c["rmse"]["gibbs_reference"]
    assert r["diagnostics"]["gibbs_reference"]["replayed"] is True
    # a record of other simulations (another seed) is refused at start-up, naming the key and what differs
    bad = run_otm_in_process(["filter", *cmd[4:5], "model.dim=2", "model.coupling=0.3", "filter.reference_chains=200",
                              *cmd[6:-1], "seed=5", f"filter.reference_from={coupled}", "hydra.run.dir=bad3"],
                             tmp_path)
    assert bad.returncode == 2 and "filter.reference_from: recorded with other settings" in bad.stderr
    assert "seed 0 there, 5 here" in bad.stderr


def test_the_iterations_rule_grows_with_the_dimension():
    from omegaconf import OmegaConf

    from otm.settings import ConfigError, per_dims

    assert [per_dims(d, 8, 100) for d in (1, 8, 9, 16, 17)] == [100, 100, 200, 200, 300]
    with pytest.raises(ConfigError, match="per"):
        per_dims(8, 0, 100)
    for d, want in ((8, 300), (16, 600)):
        proc = subprocess.run([sys.executable, "-m", "otm", "filter", "model=torus_dynamic", f"model.dim={d}",
                               "--cfg", "job", "--resolve"], capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, proc.stderr[-2000:]
        assert OmegaConf.create(proc.stdout).filter.iterations_first == want


def test_the_path_mirror_is_an_involution_that_keeps_the_readings_now_and_every_move_of_the_whole_ring():
    model = TorusRangeSensor(dim=5, coupling=0.3)
    sim = model.simulate(2, 6, G().manual_seed(4))
    path = sim.truth.double().unsqueeze(1)                                        # (K, 1, T + 1, d)
    inputs = [sim.inputs[:, t] for t in range(6)]
    mirrored = model.path_mirror(path, inputs)
    torch.testing.assert_close(model.path_mirror(mirrored, inputs), path % TWO_PI, rtol=0, atol=1e-12)
    y = sim.observations[:, -1]
    torch.testing.assert_close(model.angle_log_likelihoods(y, mirrored[:, :, -1]),
                               model.angle_log_likelihoods(y, path[:, :, -1]))
    moves = [model.transition_log_density(p[:, :, :-1], p[:, :, 1:], sim.inputs[:, 0]) for p in (path, mirrored)]
    torch.testing.assert_close(moves[1], moves[0])
    # one angle alone mirrored breaks its neighbours' moves
    one = path.clone()
    one[..., 2] = mirrored[..., 2]
    assert bool((model.transition_log_density(one[:, :, :-1], one[:, :, 1:], sim.inputs[:, 0]).sum(-1)
                 < moves[0].sum(-1) - 1.0).all())
