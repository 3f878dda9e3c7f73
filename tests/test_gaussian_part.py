"""The OT filter's Gaussian part: the manifold's chart, the closed-form Gaussian OT map in phi and U,
and the check that keeps a run's learned correction only where it beats that map."""

from __future__ import annotations

import math

import torch

from otm.filtering import make_filters, run_filters
from otm.filtering.models import SE2Localization
from otm.filtering.ot_filter import gaussian_conditional_map
from otm.manifolds import SE2, SO3, Circle, Euclidean
from otm.manifolds.se2 import compose, group_exp, inverse
from otm.metrics import energy_distance, energy_distance_gaps, energy_distances
from otm.networks import build_networks
from otm.settings import NetworkSettings
from tests.test_user_model import ot_gap_to_kalman

G = torch.Generator


def test_the_se2_chart_is_the_left_invariant_group_chart():
    m = SE2()
    g = G().manual_seed(0)
    base = torch.cat([3 * torch.randn(50, 2, generator=g), 6.0 * torch.rand(50, 1, generator=g)], -1)
    v = torch.cat([2 * torch.randn(50, 2, generator=g), 5.0 * torch.rand(50, 1, generator=g) - 2.5], -1)
    v = v.double()
    base = base.double()
    z = m.chart_exp(base, v)
    torch.testing.assert_close(z, compose(base, group_exp(v)))
    torch.testing.assert_close(m.chart_log(base, z), v, rtol=0, atol=1e-10)       # |v_theta| < pi: inverse
    torch.testing.assert_close(m.chart_log(base, base), torch.zeros_like(v), rtol=0, atol=1e-12)
    # left invariance: moving base and z by the same pose leaves the coordinates as they are
    h = torch.tensor([1.0, -2.0, 0.7], dtype=torch.float64)
    torch.testing.assert_close(m.chart_log(compose(h, base), compose(h, z)), v, rtol=0, atol=1e-10)
    # the relative heading is wrapped into (-pi, pi]: a point just across the cut reads as a small angle
    near = torch.tensor([[0.0, 0.0, 2 * math.pi - 0.01]], dtype=torch.float64)
    assert abs(float(m.chart_log(torch.zeros(1, 3, dtype=torch.float64), near)[0, 2]) + 0.01) < 1e-12
    torch.testing.assert_close(compose(inverse(base), base)[:, :2], torch.zeros(50, 2, dtype=torch.float64),
                               rtol=0, atol=1e-12)


def test_other_manifolds_keep_the_riemannian_chart():
    g = G().manual_seed(1)
    for m in (Circle(), SO3(), Euclidean(3)):
        x = m.random_uniform(20, generator=g)
        b = m.random_uniform(20, generator=g)
        torch.testing.assert_close(m.chart_log(b, x), m.log(b, x))


def _fitted_networks(manifold, x, y, runs=1, seed=0):
    phi, field = build_networks(manifold, NetworkSettings(width=16), seed, "cpu", cond_dim=y.shape[-1],
                                runs=runs, affine_part=True)
    gauss = gaussian_conditional_map(manifold, x, y)
    for net in (phi, field):
        net.set_affine_part(*gauss)
        net.standardise_condition(y)
    return phi, field, gauss


def test_the_gaussian_part_is_the_kalman_update_and_phi_its_dual_potential():
    # linear-Gaussian pairs in R^3 with a 2-d observation of the first two coordinates
    g = G().manual_seed(2)
    m = Euclidean(3)
    n = 4000
    lsq = torch.tensor([[1.0, 0.0, 0.0], [0.6, 0.8, 0.0], [0.3, -0.2, 0.5]])
    x = (torch.randn(1, n, 3, generator=g) @ lsq.T + torch.tensor([1.0, -2.0, 0.5])).double()
    y = x[..., :2] + 0.7 * torch.randn(1, n, 2, generator=g, dtype=torch.float64)
    phi, field, (base, a, gain, ybar, c, vbar, p) = _fitted_networks(m, x.float(), y.float())
    # untrained (the networks start at 0) the map is the Gaussian OT map: it moves the sample's mean by
    # the Kalman gain and gives the Kalman covariance exactly, for every observation
    y_obs = torch.tensor([0.4, -1.0])
    moved = m.exp(x[0].float(), -field(x[0].float(), y_obs.expand(n, 2))).double()
    d = x[0] - x[0].mean(0)
    p_xx = d.T @ d / (n - 1)
    p_xy = p_xx[:, :2]
    s = p_xx[:2, :2] + 0.49 * torch.eye(2, dtype=torch.float64)
    k = p_xy @ torch.linalg.inv(s)
    mean_want = x[0].mean(0) + k @ (y_obs.double() - x[0, :, :2].mean(0))
    cov_want = p_xx - k @ p_xy.T
    torch.testing.assert_close(moved.mean(0), mean_want, rtol=0, atol=0.03)     # y's sample moments
    dm = moved - moved.mean(0)
    torch.testing.assert_close(dm.T @ dm / (n - 1), cov_want, rtol=0, atol=0.03)
    # the map's own A: A P A = P - B C_yv in the fitted moments, to round-off
    dy = y[0] - y[0].mean(0)
    c_vy = d.T @ dy / (n - 1)
    torch.testing.assert_close(a[0] @ p[0] @ a[0], p[0] - gain[0] @ c_vy.T, rtol=1e-5, atol=1e-7)
    # phi's stationarity: z - grad phi(z) is the inverse map A^-1 (z - s(y))
    z = torch.randn(64, 3, generator=g)
    yy = torch.randn(64, 2, generator=g)
    grad = m.riemannian_grad(lambda w: phi(w, yy), z)
    pre = z - grad
    back = m.exp(pre, -field(pre, yy))
    torch.testing.assert_close(back, z, rtol=0, atol=1e-4)


def test_the_field_moves_points_exactly_to_the_chart_map_on_a_group():
    # on SE(2) -log_z(chart_exp(base, w)) is exact; v - w would only agree to first order
    m = SE2()
    g = G().manual_seed(3)
    x = torch.cat([torch.randn(2, 500, 2, generator=g), 0.8 * torch.randn(2, 500, 1, generator=g)], -1)
    x = m.wrap(x)
    y = x[..., :2] + torch.randn(2, 500, 2, generator=g)
    phi, field, (base, a, gain, ybar, c, vbar, p) = _fitted_networks(m, x, y, runs=2)
    moved = m.exp(x, -field(x, y))
    v = m.chart_log(base[:, None].expand_as(x), x)
    w = v @ a.float().transpose(-1, -2) + ((y - ybar[:, None].float()) @ gain.float().transpose(-1, -2)) + \
        c[:, None].float()
    want = m.chart_exp(base[:, None].expand_as(x), w)
    torch.testing.assert_close(m.log(want, moved), torch.zeros_like(v), rtol=0, atol=2e-5)
    # a trained-looking network adds a correction; dropping it in one run leaves that run Gaussian
    with torch.no_grad():
        for net in (phi, field):
            net.body.weights[-1].normal_(generator=g)
    hidden = [w.detach().clone() for w in field.body.weights[:-1]]
    with torch.no_grad():
        assert float((field(x, y) - field.gaussian_field(x, y)).abs().amin(-1).amax()) > 1e-3
        field.drop_correction(torch.tensor([True, False]), G().manual_seed(5))
        diff = (field(x, y) - field.gaussian_field(x, y)).abs().amax((-1, -2))
    assert float(diff[0]) == 0.0 and float(diff[1]) > 1e-3
    # the dropped run's whole network is drawn afresh (a lost game's hidden layers are not kept), the
    # other run's is untouched, and the same generator draws the same network
    for before, after in zip(hidden, field.body.weights[:-1]):
        assert not torch.equal(before[0], after[0]) and torch.equal(before[1], after[1])
        bound = 1.0 / before.shape[1] ** 0.5
        assert float(after[0].detach().abs().max()) <= bound
    again = [w.detach().clone() for w in field.body.weights[:-1]]
    field.drop_correction(torch.tensor([True, False]), G().manual_seed(5))
    assert all(torch.equal(a, w) for a, w in zip(again, field.body.weights[:-1]))


def test_batched_energy_distances_agree_with_the_single_run_metric():
    g = G().manual_seed(4)
    a = torch.randn(3, 200, 4, generator=g)
    b = torch.randn(3, 150, 4, generator=g) + torch.tensor([0.0, 0.3, 1.0])[:, None, None]
    m = Euclidean(4)
    got = energy_distances(a, b, runs_per_chunk=2)
    want = torch.tensor([energy_distance(m, a[i], b[i]) for i in range(3)], dtype=torch.float64)
    torch.testing.assert_close(got, want, rtol=1e-6, atol=1e-9)
    assert got[0] < got[1] < got[2]
    # the check's difference of two distances to one target, without the target's own pair term
    c = torch.randn(3, 120, 4, generator=g) + 0.5
    torch.testing.assert_close(energy_distance_gaps(b, c, a), energy_distances(b, a) - energy_distances(c, a),
                               rtol=1e-9, atol=1e-12)


def test_the_ot_filter_with_its_gaussian_part_tracks_the_kalman_posterior():
    gap, post_sd, out, _ = ot_gap_to_kalman(20, {"iterations_first": 50, "gaussian_part": True, "recentre": True})
    # as close as the EnKF: the Gaussian map is the exact update here, the network only adds noise
    assert gap < 0.25 * post_sd, (gap, post_sd)
    kept = out.diagnostics["ot"]["gaussian_kept"]
    assert 0.0 <= kept <= 1.0


def test_an_amortised_map_trains_every_kth_update_and_still_tracks_the_kalman_posterior(monkeypatch):
    from otm.transport.trainer import Trainer
    fits = []
    fit = Trainer.fit
    monkeypatch.setattr(Trainer, "fit", lambda self, *a, **k: fits.append(self.s.iterations) or fit(self, *a, **k))
    gap, post_sd, out, _ = ot_gap_to_kalman(20, {"iterations_first": 50, "gaussian_part": True, "recentre": True,
                                                 "train_every": 3})
    # training at the 1st update (fresh), then at the 4th, 7th, ...; every update refits the Gaussian part
    # and checks the reused correction, so it tracks the Kalman posterior as the trained-every-update filter does
    updates = out.diagnostics["ot"]["updates"]
    assert updates >= 4 and fits == [50] + [20] * ((updates - 1) // 3)
    assert gap < 0.25 * post_sd, (gap, post_sd)


def test_localization_ot_filter_with_the_group_chart_corrects_the_heading():
    # 4 runs, 6 GPS updates: the heading error falls as the IEKF's does
    model = SE2Localization(duration=40.0)
    sim = model.simulate(4, 600, G().manual_seed(0))
    filters = make_filters(["ot", "iekf"], particles=300, optimizer={"iterations": 10},
                           filter={"iterations_first": 20, "obs_per_particle": 5, "gaussian_part": True,
                                     "recentre": True})
    out = run_filters(model, sim, filters)
    late = {k: float(v["heading"][:, -100:].mean().sqrt()) for k, v in out.sq_errors.items()}
    early = {k: float(v["heading"][:, :50].mean().sqrt()) for k, v in out.sq_errors.items()}
    assert late["ot"] < 0.5 * early["ot"], (early, late)
    assert late["ot"] < 1.5 * late["iekf"] + 2.0, late


def test_the_calibration_check_finds_a_correction_that_contracts_the_particles():
    """X ~ N(0, 1), Y = X + W, W ~ N(0, 1): the OT map to the posterior N(y/2, 1/2) is x -> y/2 + x/sqrt(2).
    A 'correction' that halves the particles' spread about the posterior mean, or doubles it, scores worse
    than that Gaussian map; the map itself scores as it does (its gap 0)."""
    from otm.filtering.ot_filter import calibration_gaps

    class Field:
        def __init__(self, spread):
            self.spread = spread

        def gaussian_field(self, x, y):
            return x - (0.5 * y + x / math.sqrt(2.0))          # exp_x(-U) = y/2 + x/sqrt(2)

        def __call__(self, x, y):
            return x - (0.5 * y + self.spread * x / math.sqrt(2.0))

    g = G().manual_seed(1)
    m = Euclidean(1)
    moving = torch.randn(3, 1000, 1, generator=g).double()
    x = torch.randn(3, 200, 1, generator=g).double()
    y = x + torch.randn(3, 200, 1, generator=g).double()
    assert bool((calibration_gaps(m, Field(0.5), moving, x, y, g).mean(1) > 0.3).all())
    torch.testing.assert_close(calibration_gaps(m, Field(1.0), moving, x, y, g),
                               torch.zeros(3, 32, dtype=torch.float64), rtol=0, atol=1e-9)
    assert bool((calibration_gaps(m, Field(2.0), moving, x, y, g).mean(1) > 0.1).all())
