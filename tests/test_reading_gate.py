"""The reading gate of the OT filter's Gaussian part and of the gated EnKF (otm.filtering.gating): spurious
readings clipped in the measurement and trimmed from the gain's fit, checked against the Kalman update of the
clean pairs."""

from __future__ import annotations

import torch

from otm.filtering.gating import ReadingGate
from otm.filtering.ot_filter import gaussian_conditional_map
from otm.manifolds import Euclidean

G = torch.Generator
R = 0.3                                              # the clean readings' noise std
H = torch.tensor([[1.0, 0.0], [0.5, 1.0], [0.0, -1.0]], dtype=torch.float64)
P = torch.tensor([[1.0, 0.3], [0.3, 0.5]], dtype=torch.float64)


def contaminated_pairs(n: int, spurious: float, g):
    """Two runs of linear-Gaussian pairs x ~ N(0, P), y = H x + N(0, R^2), each reading component
    replaced with probability ``spurious`` by a draw uniform on [-20, 20]; and which were."""
    x = torch.randn(2, n, 2, generator=g, dtype=torch.float64) @ torch.linalg.cholesky(P).T
    y = x @ H.T + R * torch.randn(2, n, 3, generator=g, dtype=torch.float64)
    bad = torch.rand(2, n, 3, generator=g, dtype=torch.float64) < spurious
    y = torch.where(bad, 40 * torch.rand(2, n, 3, generator=g, dtype=torch.float64) - 20, y)
    return x, y, bad


def kalman(keep):
    """The Kalman gain and posterior covariance of the clean model reading the components ``keep``."""
    h = H[keep]
    s = h @ P @ h.T + R ** 2 * torch.eye(h.shape[0], dtype=torch.float64)
    k = P @ h.T @ torch.linalg.inv(s)
    return k, P - k @ h @ P


def test_the_gate_clips_a_spurious_component_and_trims_the_pairs_with_one():
    g = G().manual_seed(0)
    x, y, bad = contaminated_pairs(4000, 0.1, g)
    gate = ReadingGate.fit(y, threshold=4.0).refine(x, y)
    # the clean pairs are inside; of the spurious ones only those that fell near the clean readings' line
    clean = ~bad.any(-1)
    assert gate.inside[clean].double().mean() > 0.999
    assert gate.inside[~clean].double().mean() < 0.05
    y_obs = torch.tensor([[0.5, 1.0, 15.0], [0.2, -9.0, 0.4]], dtype=torch.float64)
    clipped = gate.clip(y_obs)
    half = 4.0 * gate.scale
    assert torch.equal(clipped[0, :2], y_obs[0, :2]) and torch.equal(clipped[1, [0, 2]], y_obs[1, [0, 2]])
    torch.testing.assert_close(clipped[0, 2], gate.centre[0, 2] + half[0, 2])
    torch.testing.assert_close(clipped[1, 1], gate.centre[1, 1] - half[1, 1])
    assert gate.clipped_share(y_obs) == 2 / 6
    # the robust scale is near the clean readings' std (10% of spurious ones widen the MAD by about a tenth);
    # the plain std of all readings is three times it
    clean_std = torch.stack([y[k][clean[k]].std(0) for k in range(2)])
    torch.testing.assert_close(gate.scale, clean_std, rtol=0.2, atol=0)
    assert torch.all(y.std(1) > 3 * clean_std)


def test_the_gated_gaussian_map_is_the_kalman_update_of_the_clean_pairs():
    g = G().manual_seed(1)
    x, y, _ = contaminated_pairs(20000, 0.1, g)
    y_obs = torch.tensor([[0.5, 1.0, 0.2], [0.2, 0.3, -0.4]], dtype=torch.float64)
    gate = ReadingGate.fit(y, threshold=4.0).refine(x, y)
    m = Euclidean(2)
    base, a, gain, ybar, c, vbar, p = gaussian_conditional_map(m, x, y, gate.weights)
    moved = x @ a.transpose(1, 2) + (gate.clip(y_obs) - ybar)[:, None] @ gain.transpose(1, 2) + c[:, None]
    k, cov = kalman([0, 1, 2])
    for run in range(2):
        torch.testing.assert_close(moved[run].mean(0), k @ y_obs[run], rtol=0, atol=0.03)
        d = moved[run] - moved[run].mean(0)
        torch.testing.assert_close(d.T @ d / (d.shape[0] - 1), cov, rtol=0, atol=0.02)
    # without the gate the spurious readings shrink the gain: the posterior mean falls short of Kalman's
    _, a0, gain0, ybar0, c0, _, _ = gaussian_conditional_map(m, x, y)
    assert (gain0 - k).abs().max() > 0.2, gain0


def test_the_gate_keeps_the_gaussian_map_filter_on_track_through_spurious_detections():
    # 4 runs, 6 detections with a 30% chance each of a spurious return, a 5 deg heading prior: gated, the
    # Gaussian map filter's position error stays well below the ungated one's, which each spurious return throws
    import math

    from otm.filtering import make_filters, run_filters
    from otm.filtering.models import SE2Landmarks

    model = SE2Landmarks(outlier_prob=0.3, duration=40.0, heading_std=math.radians(5.0))
    sim = model.simulate(4, 600, G().manual_seed(0))
    position = {}
    for gate in (0.0, 4.0):
        filters = make_filters(["gaussian"], particles=500, filter={"obs_per_particle": 5, "gaussian_part": True,
                                                                    "gate": gate})
        out = run_filters(model, sim, filters)
        position[gate] = float(out.sq_errors["gaussian"]["position"][:, 150:].mean().sqrt())
    assert position[4.0] < 0.65 * position[0.0], position
    filters = make_filters(["ot"], particles=200, optimizer={"iterations": 5},
                           filter={"iterations_first": 10, "obs_per_particle": 5, "gaussian_part": True,
                                   "recentre": True, "gate": 4.0})
    clipped = run_filters(model, sim, filters).diagnostics["ot"]["gate_clipped"]
    # two detections of two coordinates each, 30% of them spurious: some are clipped, most not
    assert 0.0 < clipped < 0.5, clipped


def test_the_gated_enkf_is_the_plain_one_with_a_gate_that_holds_everything():
    from otm.filtering.enkf import enkf_update_simulated

    x, y, _ = contaminated_pairs(500, 0.0, G().manual_seed(2))
    y_obs = torch.tensor([[0.5, 1.0, 0.2], [0.2, 0.3, -0.4]], dtype=torch.float64)
    torch.testing.assert_close(enkf_update_simulated(x, y, y_obs, gate=1e12), enkf_update_simulated(x, y, y_obs))


def test_the_gated_enkf_moves_the_ensemble_as_kalman_through_spurious_readings():
    from otm.filtering.enkf import enkf_update_simulated

    x, y, _ = contaminated_pairs(20000, 0.1, G().manual_seed(3))
    y_obs = torch.tensor([[0.5, 1.0, 0.2], [0.2, 30.0, -0.4]], dtype=torch.float64)   # run 1: a spurious return
    k, cov = kalman([0, 1, 2])
    moved = enkf_update_simulated(x, y, y_obs, gate=4.0, generator=G().manual_seed(4))
    gated = moved.mean(1)
    torch.testing.assert_close(gated[0], k @ y_obs[0], rtol=0, atol=0.05)
    # the spurious members' readings replaced by clean ones: the Kalman spread too
    d = moved[0] - gated[0]
    torch.testing.assert_close(d.T @ d / (d.shape[0] - 1), cov, rtol=0, atol=0.01)
    # the spurious component moves the ensemble by at most the gain times the gate's half-width
    assert (gated[1] - k @ y_obs[1]).abs().max() > 1.0 and gated[1].abs().max() < 3.0, gated[1]
    # without the gate the spurious readings shrink the gain, and the spurious return throws the ensemble
    plain = enkf_update_simulated(x, y, y_obs).mean(1)
    assert (plain[0] - k @ y_obs[0]).abs().max() > 0.1, plain[0]


def test_the_gated_enkf_needs_a_gate():
    import pytest

    from otm.checks import ConfigError
    from otm.filtering import make_filters

    with pytest.raises(ConfigError, match="filter.gate"):
        make_filters(["enkf_gated"], particles=10)
    assert make_filters(["enkf_gated"], particles=10, filter={"gate": 2.0})["enkf_gated"].gate == 2.0
