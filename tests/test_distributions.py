"""Distributions: the paper's families, mixtures, config errors."""

import math

import pytest
import torch
from omegaconf import OmegaConf

from otm.distributions import DistributionConfigError, build_distribution
from otm.manifolds import SE2, SO3, Circle

CONF = __import__("pathlib").Path(__file__).resolve().parents[1] / "otm" / "conf" / "distribution"


def g(seed=0):
    return torch.Generator().manual_seed(seed)


def load(name):
    return OmegaConf.to_container(OmegaConf.load(CONF / f"{name}.yaml"))


def test_so3_paper_families_have_the_paper_form():
    m, cfg = SO3(), load("so3")
    p = build_distribution(m, cfg["source"], "source").sample(500, g()).double()
    q = build_distribution(m, cfg["target"], "target").sample(500, g(1)).double()
    c, s = p[:, 0, 0], p[:, 0, 1]
    expected_p = torch.stack([torch.stack([c, s, 0 * c], -1),
                              torch.stack([0 * c, 0 * c, 1 + 0 * c], -1),
                              torch.stack([s, -c, 0 * c], -1)], -2)
    assert torch.allclose(p, expected_p, atol=1e-6)
    c, s = -q[:, 0, 0], -q[:, 0, 1]
    expected_q = torch.stack([torch.stack([-c, -s, 0 * c], -1),
                              torch.stack([-s, c, 0 * c], -1),
                              torch.stack([0 * c, 0 * c, -1 + 0 * c], -1)], -2)
    assert torch.allclose(q, expected_q, atol=1e-6)
    # U uniform on [0, 2pi): the angle atan2(s, c) is uniform
    u = torch.remainder(torch.atan2(p[:, 0, 1], p[:, 0, 0]), 2 * math.pi)
    assert abs(u.mean().item() - math.pi) < 0.2


def test_wrapped_gaussian_on_circle():
    m = Circle()
    x = build_distribution(m, {"kind": "gaussian", "mean": math.pi, "scale": 0.1}, "d").sample(20000, g())
    assert ((x >= 0) & (x < 2 * math.pi)).all()
    assert abs(x.mean().item() - math.pi) < 0.01 and abs(x.std().item() - 0.1) < 0.005
    w = build_distribution(m, {"kind": "gaussian", "mean": 0.0, "scale": 0.1}, "d").sample(20000, g())
    assert ((w < 0.5) | (w > 2 * math.pi - 0.5)).all()  # wrapped around 0


def test_mixture_weights_and_components():
    m = Circle()
    spec = load("s1_mixture")["target"]
    spec["components"]["a"]["weight"], spec["components"]["b"]["weight"] = 0.8, 0.2
    spec["components"]["a"]["scale"] = spec["components"]["b"]["scale"] = 0.2
    x = build_distribution(m, spec, "target").sample(20000, g())
    near_zero = (torch.minimum(x, 2 * math.pi - x) < 1.0).float().mean().item()
    assert abs(near_zero - 0.8) < 0.02


def test_se2_gaussian_per_coordinate_scale():
    x = build_distribution(SE2(), load("se2")["target"], "target").sample(20000, g())
    assert torch.allclose(x[:, :2].mean(0), torch.tensor([1.0, 0.5]), atol=0.02)
    assert abs(x[:, 2].mean().item() - math.pi / 2) < 0.02


@pytest.mark.parametrize("spec, key", [
    ({"kind": "nope"}, "d.kind"),
    ({"kind": "gaussian", "mean": 0.0, "scale": -1.0}, "d.scale"),
    ({"kind": "gaussian", "mean": 0.0, "scale": 1.0, "sigma": 2}, "d.sigma"),
    ({"kind": "mixture", "components": {"a": {"kind": "uniform", "weight": 0.7},
                                        "b": {"kind": "uniform", "weight": 0.7}}}, "weight"),
    ({"kind": "mixture", "components": {"a": {"kind": "uniform", "weight": -0.5},
                                        "b": {"kind": "uniform", "weight": 1.5}}}, "weight"),
    ({"kind": "gaussian", "mean": [1.0, 2.0], "scale": 1.0}, "d"),
])
def test_bad_specs_name_the_key(spec, key):
    with pytest.raises(DistributionConfigError, match=key.replace(".", r"\.")):
        build_distribution(SE2() if spec.get("mean") == [1.0, 2.0] else Circle(), spec, "d")
