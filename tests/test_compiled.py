"""The compiled training steps (otm/transport/compiled.py) compute what the eager trainer computes.

Same seed, same batches: the functional steps (torch.func, in-place Adam) give the eager
autograd steps' parameters, Adam state and objective, run as plain Python and through
torch.compile; a compile that fails leaves an eager trainer. (Speed: `make bench`.)
"""

import json
import logging

import pytest
import torch

from otm.config import ConfigError, parse_compile
from otm.manifolds import SE2, SO3, Circle
from otm.networks import Potential, VectorField
from otm.transport import compiled
from otm.transport.compiled import AUTO_FROM_ITERATIONS, resolve_compile
from otm.transport.trainer import OptimizerSettings, TrainData, Trainer

from conftest import TINY, run_otm


def setup(m, runs=1, cond_dim=0, compile=False, n=300):
    torch.manual_seed(0)
    kw = dict(width=16, blocks=2, input_gain=5.0, runs=runs, cond_dim=cond_dim)
    phi, field = Potential(m, **kw), VectorField(m, **kw)
    g = torch.Generator().manual_seed(1)
    p = torch.stack([m.random_uniform(n, g) for _ in range(runs)])
    q = torch.stack([m.random_uniform(n, g) for _ in range(runs)])
    y = torch.randn(runs, n, cond_dim, generator=g) if cond_dim else None
    if cond_dim:
        for net in (phi, field):
            net.standardise_condition(y)
    s = OptimizerSettings(iterations=100, batch_size=32, phi_batch_size=64, inner_steps=3, ema_decay=0.9)
    return Trainer(m, phi, field, s, seed=3, compile=compile), TrainData(p, q, y, y)


def state(tr):
    return ([p.detach().clone() for p in (*tr.phi.parameters(), *tr.field.parameters())],
            [t.clone() for opt in (tr.opt_phi, tr.opt_field) for t in (*opt.exp_avg, *opt.exp_avg_sq, *opt.steps)],
            [p.clone() for e in tr.ema for p in e.module.parameters()])


def assert_same(a, b, atol):
    for xs, ys in zip(a, b, strict=True):
        for x, y in zip(xs, ys, strict=True):
            assert torch.allclose(x, y, atol=atol, rtol=1e-4), (x - y).abs().max()


@pytest.mark.parametrize("m,runs,cond_dim", [(Circle(), 1, 0), (SE2(), 2, 0), (SO3(), 2, 3)],
                         ids=["s1", "se2-stacked", "so3-stacked-conditional"])
def test_functional_steps_equal_the_eager_steps(monkeypatch, m, runs, cond_dim):
    eager, data = setup(m, runs, cond_dim)
    monkeypatch.setattr(compiled, "compiled_steps", lambda device_type: (compiled.u_step, compiled.phi_step))
    monkeypatch.setattr("otm.transport.trainer.compiled_steps", compiled.compiled_steps)
    functional, _ = setup(m, runs, cond_dim, compile=True)
    assert functional.compiled and not eager.compiled
    j_eager = torch.stack([eager.step(data) for _ in range(4)])
    j_func = torch.stack([functional.step(data) for _ in range(4)])
    assert j_eager.shape == (4, runs)
    assert torch.allclose(j_func, j_eager, atol=1e-5, rtol=1e-4)
    assert_same(state(functional), state(eager), atol=1e-6)
    assert float(functional.opt_field.steps[0]) == 4 * 3 and float(functional.opt_phi.steps[0]) == 4


@pytest.fixture
def float64():
    old = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    yield torch.float64
    torch.set_default_dtype(old)


def test_compiled_steps_equal_the_eager_steps(float64):
    """Through torch.compile (inductor, C++ wrapper): stacked conditional runs, as the dynamic filter has.

    In float64 (float32 runs through the CLI test below): dynamo once took Adam's 0-d float64 step
    counters for Python scalars and dropped their increments (NaN from the first step)."""
    m = Circle()
    eager, data = setup(m, runs=2, cond_dim=1)
    fast, _ = setup(m, runs=2, cond_dim=1, compile=True)
    j_eager = torch.stack([eager.step(data) for _ in range(3)])
    j_fast = torch.stack([fast.step(data) for _ in range(3)])
    assert fast.compiled and next(fast.phi.parameters()).dtype == float64
    assert float(fast.opt_field.steps[0]) == 3 * 3 and float(fast.opt_phi.steps[0]) == 3
    assert torch.allclose(j_fast, j_eager, atol=1e-5, rtol=1e-4)
    assert_same(state(fast), state(eager), atol=1e-5)


def test_a_failed_compile_trains_eagerly(monkeypatch, caplog):
    def broken(*args, **kwargs):
        raise RuntimeError("no C++ compiler found")

    monkeypatch.setattr("otm.transport.trainer.compiled_steps", lambda device_type: (broken, broken))
    eager, data = setup(Circle())
    fallback, _ = setup(Circle(), compile=True)
    with caplog.at_level(logging.WARNING, logger="otm.transport.trainer"):
        fallback.step(data)
    eager.step(data)
    assert not fallback.compiled
    assert "torch.compile failed (RuntimeError: no C++ compiler found); training eagerly" in caplog.text
    assert_same(state(fallback), state(eager), atol=0)


def test_the_lipschitz_penalty_keeps_the_eager_step():
    m = SO3()
    torch.manual_seed(0)
    s = OptimizerSettings(lipschitz_penalty=1.0)
    tr = Trainer(m, Potential(m, width=8), VectorField(m, width=8), s, compile=True)
    assert not tr.compiled


def test_compile_setting():
    assert resolve_compile("auto", AUTO_FROM_ITERATIONS) and not resolve_compile("auto", AUTO_FROM_ITERATIONS - 1)
    assert resolve_compile(True, 1) and not resolve_compile(False, 10 ** 6)
    assert parse_compile({"compile": "auto"}) == "auto"
    with pytest.raises(ConfigError, match=r"compile='yes': allowed: true, false, auto"):
        parse_compile({"compile": "yes"})


def test_otm_train_compiled_equals_eager_and_auto_skips_short_runs(workdir):
    """`otm train compile=true` (float32, the shipped C++-wrapper path) against the default, which
    leaves a 20-iteration run eager: the same objective and the same maps' metrics."""
    metrics = {}
    for setting in ("true", None):
        run_dir = workdir / str(setting)
        extra = [f"compile={setting}"] if setting else []
        proc = run_otm(["train", *TINY, *extra, f"hydra.run.dir={run_dir}"], cwd=workdir)
        metrics[setting] = json.loads((run_dir / "metrics.json").read_text())
        assert ("training steps through torch.compile" in proc.stderr + proc.stdout) is (setting == "true")
    fast, eager = metrics["true"], metrics[None]
    assert fast["compiled"] is True and eager["compiled"] is False
    assert fast["final_objective"] == pytest.approx(eager["final_objective"], rel=1e-3, abs=1e-4)
    for key in ("ed_forward", "ed_backward", "cost_forward", "cost_backward"):
        assert fast[key] == pytest.approx(eager[key], rel=1e-2, abs=1e-4), key
