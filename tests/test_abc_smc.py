"""Likelihood-free filtering: ABC-SMC against the Kalman filter, its simulation count, the EnKF on simulated
readings, and the filters that need p(y | x) refusing a model without one."""

from __future__ import annotations

import pytest
import torch

from otm.filtering import StateSpaceModel, make_filters, run_filters
from otm.filtering.abc_smc import ABCSMCFilter
from otm.filtering.models import SE2Landmarks
from test_user_model import R_STD, RandomWalk


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)


class SimulatorOnly(RandomWalk):
    """The random walk with its readings from the simulator alone: no noise_std, no log_likelihood."""

    noise_std = None
    log_likelihood = StateSpaceModel.log_likelihood

    def observe(self, x, generator=None):
        return x + R_STD * torch.randn(x.shape, generator=generator)


def _spread(x):
    return float(x.std(1).mean())


def test_abc_smc_reaches_the_kalman_posterior_and_each_stage_narrows_it():
    model = RandomWalk()
    sim = model.simulate(6, 8, torch.Generator().manual_seed(0))
    filters = make_filters(["iekf", "sir"], particles=2000)
    filters["abc_smc"] = ABCSMCFilter(2000, keep=0.5, moves=1, min_accept=0.05, max_stages=12)
    filters["one_stage"] = ABCSMCFilter(2000, keep=0.5, moves=1, min_accept=0.05, max_stages=1)
    out = run_filters(model, sim, filters)
    kalman = out.estimates["iekf"]
    post_sd = float(filters["iekf"].P.diagonal(dim1=-2, dim2=-1).sqrt().mean())
    gap = {k: float((out.estimates[k] - kalman).norm(dim=-1).mean()) for k in ("sir", "abc_smc", "one_stage")}
    # the ABC posterior of a small tolerance: its mean as near the Kalman mean as SIR's is, its spread the Kalman one
    assert gap["abc_smc"] < 0.25 * post_sd, (gap, post_sd)
    assert abs(_spread(filters["abc_smc"].x) / post_sd - 1) < 0.15, (_spread(filters["abc_smc"].x), post_sd)
    # one stage (the nearest half of the readings) is rejection ABC with a wide tolerance: too wide a posterior
    assert _spread(filters["one_stage"].x) > 1.2 * post_sd
    d = filters["abc_smc"].diagnostics
    assert len(d["stages"]) == 4 and all(s >= 2 for s in d["stages"]) and d["tolerance"][0] < 1.0


def test_abc_smc_counts_every_simulation_it_makes():
    """With no early stop: each update reads N, then N per stage; each stage's move re-propagates N particles
    through the two ticks since the last measurement."""
    model = RandomWalk()
    sim = model.simulate(2, 6, torch.Generator().manual_seed(1))
    f = ABCSMCFilter(100, keep=0.5, moves=2, min_accept=0.0, max_stages=3)
    run_filters(model, sim, {"abc_smc": f})
    updates = len(sim.obs_ticks)
    assert f.costs["readings"] == updates * 100 * (1 + 3 * 2)
    assert f.costs["propagations"] == 6 * 100 + updates * 3 * 2 * 100 * 2
    assert f.costs["likelihoods"] == 0


def test_a_likelihood_free_model_runs_the_simulator_filters_and_refuses_the_others():
    model = SimulatorOnly()
    sim = model.simulate(4, 6, torch.Generator().manual_seed(2))
    for name in ("sir", "sir_reg", "smc_reference"):
        with pytest.raises(ValueError, match=rf"filter {name}: .*p\(y \| x\), and SimulatorOnly is likelihood-free"):
            run_filters(model, sim, make_filters([name], particles=50))
    filters = make_filters(["iekf", "enkf", "abc_smc"], particles=1000)
    out = run_filters(model, sim, filters)
    post_sd = float(filters["iekf"].P.diagonal(dim1=-2, dim2=-1).sqrt().mean())
    for name in ("enkf", "abc_smc"):
        gap = float((out.estimates[name] - out.estimates["iekf"]).norm(dim=-1).mean())
        assert gap < 0.3 * post_sd, (name, gap, post_sd)
    # the EnKF's gain from simulated readings: linear-Gaussian, so its spread is the Kalman one
    assert abs(_spread(filters["enkf"].x) / post_sd - 1) < 0.15


def test_landmark_detections_saturate_and_have_outliers():
    m = SE2Landmarks(landmarks=[(3.0, 0.0), (20.0, 0.0)], detection_std=0.1, max_range=6.0, outlier_prob=0.2)
    x = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, torch.pi / 2]], dtype=torch.float64)
    h = m.h(x)
    # in the robot's frame: ahead at 3 m, and the far landmark read at max_range along its bearing
    assert torch.allclose(h[0], torch.tensor([3.0, 0.0, 6.0, 0.0], dtype=torch.float64), atol=1e-12)
    assert torch.allclose(h[1], torch.tensor([0.0, -3.0, 0.0, -6.0], dtype=torch.float64), atol=1e-12)
    y = m.observe(x[:1].expand(20000, 3), torch.Generator().manual_seed(0)).reshape(20000, 2, 2)
    err = (y - h[0].reshape(2, 2)).norm(dim=-1)
    outlier = err > 0.6                                   # 6 detection stds
    assert abs(float(outlier.double().mean()) - 0.2 * (1 - 0.6 ** 2 / 36)) < 0.015
    assert float(y.norm(dim=-1)[outlier].max()) <= 6.0      # spurious returns lie on the sensor's disc
    inlier = y[~outlier[:, 0], 0] - h[0, :2]
    assert abs(float(inlier.std(0).mean()) - 0.1) < 0.005
    assert m.noise_std is None and "landmarks" in repr(m)
    assert make_filters(["iekf"])["iekf"].supports(m) and make_filters(["sir"])["sir"].supports(m)


def test_the_landmark_model_is_built_from_its_keys_and_refuses_bad_ones():
    from otm.filtering.state_space import model_settings
    from otm.settings import ConfigError

    m = SE2Landmarks.from_settings(model_settings({"kind": "se2_landmarks", "landmarks": [[1, 2], [3, 4], [5, 6]],
                                                   "noise_std": 0.3, "max_range": 4.0}))
    assert m.obs_dim == 6 and m.detection_std == 0.3 and m.max_range == 4.0 and m.every == 100
    for change, line in [({"outlier_prob": 1.0}, "model.outlier_prob=1.0: must lie in [0, 1)"),
                         ({"landmarks": [[1, 2, 3]]}, "model.landmarks=[[1, 2, 3]]: a non-empty list of [x, y]"),
                         ({"max_range": 0}, "model.max_range=0.0: must be > 0")]:
        with pytest.raises(ConfigError) as e:
            model_settings({"kind": "se2_landmarks", **change})
        assert str(e.value).startswith(line), str(e.value)


@pytest.mark.slow
def test_otm_filter_runs_the_likelihood_free_filters_and_refuses_sir(tmp_path):
    import json

    from conftest import run_otm

    short = ["model=se2_landmarks", "model.duration=2", "filter.steps=200", "filter.simulations=2",
             "filter.particles=64"]
    proc = run_otm(["filter", *short, "filter.filters=[enkf,sir]"], tmp_path, check=False)
    assert proc.returncode != 0
    assert "filter.filters: sir cannot run on model.kind=se2_landmarks: SIR weighs particles by p(y | x)" in proc.stderr
    run_dir = tmp_path / "lf"
    run_otm(["filter", *short, "filter.filters=[enkf,abc_smc]", f"hydra.run.dir={run_dir}"], tmp_path)
    (setup,) = json.loads((run_dir / "metrics.json").read_text())["setups"].values()
    assert set(setup["rmse"]) == {"enkf", "abc_smc"}
    cost = setup["compute"]["abc_smc"]
    # two detections; every stage's moves re-propagate the 100 ticks since the last one
    assert cost["readings"] >= 2 * 64 * 2 and cost["propagations"] >= 200 * 64 + 2 * 64 * 100
    assert len(setup["diagnostics"]["abc_smc"]["stages"]) == 2


def test_the_marker_cannot_tell_a_half_turn_and_its_errors_see_both_modes():
    from otm.filtering.models import SO3Marker
    from otm.filtering.models.so3_marker import HALF_TURN
    from otm.manifolds.so3 import random_rotations

    m = SO3Marker(detection_std=0.05, miss_prob=0.25)
    r = random_rotations(1, torch.Generator().manual_seed(0)).double()
    g = torch.Generator().manual_seed(1)
    y, y_mirror = m.observe(r.expand(40000, 3, 3), g), m.observe((HALF_TURN @ r).expand(40000, 3, 3), g)
    # the same law: both readable ways round half the time each, the same share missed
    for a in (y, y_mirror):
        seen = a.abs().sum(-1) > 0
        assert abs(float(seen.double().mean()) - 0.75) < 0.01
        plus = (a[seen] @ m.h(r)[0]) > 0
        assert abs(float(plus.double().mean()) - 0.5) < 0.01
    assert torch.allclose(y[y.abs().sum(-1) > 0].abs().mean(0), y_mirror[y_mirror.abs().sum(-1) > 0].abs().mean(0),
                          atol=0.01)

    class Cloud:
        def __init__(self, x):
            self.x = x

        def expectation(self, fn):
            return fn(self.x).double().mean(-1)

    near = r[:, None] @ expm_small(200)
    both = torch.cat([near[:, :100], HALF_TURN @ near[:, 100:]], 1)
    e_one, e_both = m.errors(r, Cloud(near)), m.errors(r, Cloud(both))
    assert float(e_one["orbit"]) == pytest.approx(float(e_both["orbit"]), rel=1e-9) and float(e_one["orbit"]) < 0.01
    assert float(e_one["balance"]) == pytest.approx(0.25) and float(e_both["balance"]) == pytest.approx(0.0)
    assert make_filters(["sir"])["sir"].supports(m)


def expm_small(n: int) -> torch.Tensor:
    """n rotations within ~0.05 rad of the identity."""
    from otm.manifolds.so3 import expm_so3

    return expm_so3(0.05 * torch.randn(n, 3, generator=torch.Generator().manual_seed(3), dtype=torch.float64))


def test_the_row_quantile_is_torch_s_without_its_size_limit():
    from otm.filtering.abc_smc import row_quantile

    x = torch.rand(3, 1001, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    for q in (0.05, 0.5, 0.93):
        assert torch.allclose(row_quantile(x, q), torch.quantile(x, q, dim=1), rtol=0, atol=1e-15)
