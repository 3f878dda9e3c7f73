"""The Python API (otm/api.py): the README's example as written, types, defaults, errors."""

from __future__ import annotations

import re
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest
import torch
import otm
from otm import fit_conditional, fit_transport, manifolds
from otm.api import default_settings
from otm.settings import FilterConfig, TrainConfig

ROOT = Path(__file__).resolve().parent.parent


def readme_example() -> str:
    text = (ROOT / "README.md").read_text()
    section = text.split("\n## Python API\n", 1)[1].split("\n## ", 1)[0]
    (code,) = re.findall(r"```python\n(.*?)```", section, flags=re.S)
    return code


@pytest.mark.slow
def test_readme_example_runs_as_written():
    from scipy.spatial.transform import Rotation

    ns: dict = {}
    exec(compile(readme_example(), "README.md (Python API)", "exec"), ns)
    so3 = manifolds.SO3()
    for name, shape in [("moved", (500, 3, 3)), ("back", (500, 3, 3)), ("path", (11, 500, 3, 3))]:
        assert isinstance(ns[name], np.ndarray) and ns[name].shape == shape, name
    assert so3.validate_points(torch.as_tensor(ns["moved"])) is None
    np.testing.assert_allclose(ns["path"][0], ns["P"][:500], atol=1e-5)  # the geodesics start at x
    np.testing.assert_allclose(ns["path"][-1], ns["moved"], atol=1e-4)   # ... and end at T(x)
    # P sits at rotation vector ~0 and Q at ~(1, 0, 0): the maps carry each to the other
    assert 0.6 < Rotation.from_matrix(ns["moved"]).as_rotvec()[:, 0].mean() < 1.4
    assert abs(Rotation.from_matrix(ns["back"]).as_rotvec()[:, 0].mean()) < 0.4
    post = ns["posterior"]
    assert post.shape == (1000,) and ((post >= 0) & (post < 2 * np.pi)).all()
    # a uniform prior has mean |theta| = pi/2; the reading (1, 0) puts the posterior near 0
    assert np.abs(np.angle(np.exp(1j * post))).mean() < 0.6


def _circle_samples(n=300, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(0, np.pi, n), rng.uniform(np.pi, 2 * np.pi, n)


def test_numpy_in_numpy_out_tensor_in_tensor_out():
    p, q = _circle_samples()
    m = fit_transport(manifolds.Circle(), p, q, iterations=5, progress=False)
    assert isinstance(m.forward(p[:7]), np.ndarray) and m.forward(p[:7]).shape == (7,)
    t = m.backward(torch.tensor(q[:7]))
    assert isinstance(t, torch.Tensor) and t.shape == (7,)
    assert m.trajectory(p[:4], 0.5).shape == (1, 4)
    np.testing.assert_allclose(m.forward(p[:7]), m.forward(torch.tensor(p[:7])).numpy())
    assert m.history["iteration"][-1] == 5


def test_defaults_are_the_commands_defaults_and_seeds_reproduce():
    """The API starts from the dataclasses `otm train` / `otm filter` compose their configs on."""
    opt, net = TrainConfig().optimizer, TrainConfig().network
    assert default_settings() == (opt, net)
    p, q = _circle_samples()
    a = fit_transport(manifolds.Circle(), p, q, iterations=3, progress=False, seed=4)
    b = fit_transport(manifolds.Circle(), p, q, iterations=3, progress=False, seed=4)
    cfg = a.config()
    for key in ("lr", "lr_final", "schedule", "inner_steps", "batch_size", "betas"):
        assert cfg["optimizer"][key] == getattr(opt, key), key
    assert cfg["optimizer"]["phi_batch_size"] == min(opt.phi_batch_size, 300)  # capped at the sample count
    assert cfg["network"] == asdict(net)
    np.testing.assert_array_equal(a.forward(p), b.forward(p))
    c = fit_conditional(manifolds.Circle(), p, np.cos(p), iterations=3, progress=False)
    assert c.config()["optimizer"]["phi_batch_size"] == FilterConfig().optimizer.phi_batch_size == 0


def test_keyword_settings_and_threads_are_restored():
    p, q = _circle_samples()
    before = torch.get_num_threads()
    m = fit_transport(manifolds.Circle(), p, q, iterations=2, lr=3e-4, width=8, blocks=1, inner_steps=2,
                      activation="tanh", progress=False, threads=1)
    assert torch.get_num_threads() == before
    assert m.config()["optimizer"]["lr"] == 3e-4 and m.config()["optimizer"]["inner_steps"] == 2
    assert m.config()["network"]["width"] == 8 and m.config()["network"]["activation"] == "tanh"
    # the networks were built with those keywords: width-8 layers, one residual block, tanh
    widths = {d for w in m.phi.parameters() for d in w.shape[-2:]}
    assert 8 in widths and 32 not in widths
    assert m.phi.body.act is torch.tanh and m.field.body.act is torch.tanh and m.phi.body.blocks == 1


@pytest.mark.parametrize("kwargs, error, match", [
    ({"lr": -1.0}, ValueError, r"^lr=-1.0: must be > 0$"),
    ({"width": 0}, ValueError, r"^width=0: must be >= 1$"),
    ({"batch_size": 1000}, ValueError, r"batch_size=1000: must be <= the number of samples \(300\)"),
    ({"device": "gpu"}, ValueError, r"device='gpu': allowed: auto, cpu, cuda"),
    ({"widht": 8}, TypeError, r"unknown keyword argument 'widht'"),
])
def test_bad_settings_name_the_key(kwargs, error, match):
    p, q = _circle_samples()
    with pytest.raises(error, match=match):
        fit_transport(manifolds.Circle(), p, q, iterations=2, progress=False, **kwargs)


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the machine without a GPU")
def test_cuda_without_gpu_is_refused():
    p, q = _circle_samples()
    with pytest.raises(ValueError, match=r"device=cuda: torch.cuda.is_available\(\) is False"):
        fit_transport(manifolds.Circle(), p, q, iterations=2, device="cuda")


def test_bad_points_are_refused():
    p, q = _circle_samples()
    with pytest.raises(ValueError, match=r"^source: row 3: "):
        fit_transport(manifolds.Circle(), np.r_[p[:2], 7.0, p[3:]], q, iterations=2)
    with pytest.raises(ValueError, match=r"^target: expected points of shape \(n, 3, 3\)"):
        fit_transport(manifolds.SO3(), np.tile(np.eye(3), (10, 1, 1)), np.zeros((10, 9)), iterations=2)
    m = fit_transport(manifolds.Circle(), p, q, iterations=2, progress=False)
    with pytest.raises(ValueError, match=r"^x: expected a batch of points"):
        m.forward(np.float64(1.0))


def test_conditional_observations_one_or_one_per_particle():
    rng = np.random.default_rng(1)
    x = rng.uniform(0, 2 * np.pi, 400)
    y = np.cos(x) + 0.1 * rng.normal(size=400)  # shape (n,): one observation value per sample
    c = fit_conditional(manifolds.Circle(), x, y, iterations=3, progress=False)
    assert c.obs_dim == 1
    prior = rng.uniform(0, 2 * np.pi, 50)
    one = c.sample_posterior(prior, [0.5])
    assert one.shape == (50,) and isinstance(one, np.ndarray)
    np.testing.assert_allclose(one, c.apply(prior, np.full((50, 1), 0.5)), atol=1e-6)
    with pytest.raises(ValueError, match=r"y: 3 observations for 50 points"):
        c.apply(prior, [0.1, 0.2, 0.3])
    with pytest.raises(ValueError, match=r"y_samples: 399 observations for 400 points"):
        fit_conditional(manifolds.Circle(), x, y[:-1], iterations=2)


def test_lazy_exports():
    assert otm.manifolds.SO3 is manifolds.SO3 and otm.manifolds.Circle is manifolds.Circle
    assert {"fit_transport", "fit_conditional", "manifolds"} <= set(dir(otm))
    with pytest.raises(AttributeError):
        otm.no_such_name  # noqa: B018
