"""One training step (otm/transport/compiled.py), run eagerly and through torch.compile: the same numbers.

Same seed, same batches: the trainer's eager steps (the step functions called as plain Python)
and its compiled ones (torch.compile around the very same functions) give the same parameters,
Adam state, weight averages and objective, up to float rounding, also with the Lipschitz penalty
(a gradient of a gradient) in the phi-step; a compile that fails leaves an eager trainer.
(Speed: `make bench`.)
"""

import json
import logging

import pytest
import torch

from otm.manifolds import SE2, SO3, Circle
from otm.networks import Potential, VectorField
from otm.settings import ConfigError, OptimizerSettings, TrainConfig
from otm.transport import compiled
from otm.transport.compiled import AUTO_FROM_ITERATIONS, resolve_compile
from otm.transport.trainer import TrainData, Trainer

from conftest import TINY, run_otm


def setup(m, runs=1, cond_dim=0, compile=False, n=300, lipschitz_penalty=0.0, steep=1.0):
    """A trainer and its data; ``steep`` scales phi's output layer (steep enough, the penalty acts)."""
    torch.manual_seed(0)
    kw = dict(width=16, blocks=2, input_gain=5.0, runs=runs, cond_dim=cond_dim)
    phi, field = Potential(m, **kw), VectorField(m, **kw)
    with torch.no_grad():
        phi.body.weights[-1].mul_(steep)
    g = torch.Generator().manual_seed(1)
    p = torch.stack([m.random_uniform(n, g) for _ in range(runs)])
    q = torch.stack([m.random_uniform(n, g) for _ in range(runs)])
    y = torch.randn(runs, n, cond_dim, generator=g) if cond_dim else None
    if cond_dim:
        for net in (phi, field):
            net.standardise_condition(y)
    s = OptimizerSettings(iterations=100, batch_size=32, phi_batch_size=64, inner_steps=3, ema_decay=0.9,
                          lipschitz_penalty=lipschitz_penalty)
    return Trainer(m, phi, field, s, seed=3, compile=compile), TrainData(p, q, y, y)


def state(tr):
    return ([p.detach().clone() for p in (*tr.phi.parameters(), *tr.field.parameters())],
            [t.clone() for opt in (tr.opt_phi, tr.opt_field) for t in (*opt.exp_avg, *opt.exp_avg_sq, *opt.steps)],
            [p.clone() for e in tr.ema for p in e.module.parameters()])


def assert_same(a, b, atol, rtol=1e-4):
    for xs, ys in zip(a, b, strict=True):
        for x, y in zip(xs, ys, strict=True):
            assert x.dtype == y.dtype and torch.allclose(x, y, atol=atol, rtol=rtol), (x - y).abs().max()


CASES = [(Circle(), 1, 0, 0.0), (SE2(), 2, 0, 0.0), (SO3(), 2, 3, 0.0), (Circle(), 1, 0, 1.0), (SO3(), 2, 3, 1.0)]
IDS = ["s1", "se2-stacked", "so3-stacked-conditional", "s1-lipschitz", "so3-stacked-conditional-lipschitz"]


@pytest.mark.parametrize("m,runs,cond_dim,penalty", CASES, ids=IDS)
def test_eager_steps_are_the_torch_func_steps(monkeypatch, m, runs, cond_dim, penalty):
    """Eagerly the steps differentiate the modules through autograd, under torch.compile through
    torch.func: run eagerly, the torch.func branch gives the same numbers, bitwise."""
    steep = 30.0 if penalty else 1.0
    eager, data = setup(m, runs, cond_dim, lipschitz_penalty=penalty, steep=steep)
    func, _ = setup(m, runs, cond_dim, lipschitz_penalty=penalty, steep=steep)
    j_eager = torch.stack([eager.step(data) for _ in range(3)])
    monkeypatch.setattr(compiled, "is_compiling", lambda: True)
    j_func = torch.stack([func.step(data) for _ in range(3)])
    assert not func.compiled and j_eager.shape == (3, runs)
    assert torch.equal(j_func, j_eager)
    assert_same(state(func), state(eager), atol=0, rtol=0)


#: an inductor compile costs 20-90 s with a cold cache, so one runs here: `otm train compile=true` below
#: (float32, the shipped C++-wrapper path). The stacked conditional case in float64 with the penalty
#: acting (stacking, observations, the gradient of a gradient, the float64 counters) is traced by dynamo
#: and AOT autograd without inductor's code generation (backend aot_eager), where the float64 counters'
#: bug lived. The other manifolds' geometry goes through the same torch.func branch, checked eagerly above.


@pytest.fixture
def float64():
    old = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    yield torch.float64
    torch.set_default_dtype(old)


def test_compiled_steps_equal_the_eager_steps_in_float64(float64, monkeypatch):
    """Stacked conditional runs in float64, the penalty acting: dynamo once took Adam's 0-d float64 step
    counters for Python scalars and dropped their increments (NaN from the first step); float32 counters,
    and bias corrections in float64. Compiled kernels sum in another order than eager ones: they agree
    to float64's epsilon times the reductions' size (batches of 64, width 16), with room for 3 steps
    (the penalty's second derivative doubles the chain)."""
    monkeypatch.setattr(compiled, "BACKEND", "aot_eager")
    monkeypatch.setattr(compiled, "_COMPILED", {})
    m = Circle()
    eager, data = setup(m, runs=2, cond_dim=1, lipschitz_penalty=1.0, steep=30.0)
    fast, _ = setup(m, runs=2, cond_dim=1, compile=True, lipschitz_penalty=1.0, steep=30.0)
    j_eager = torch.stack([eager.step(data) for _ in range(3)])
    j_fast = torch.stack([fast.step(data) for _ in range(3)])
    assert fast.compiled and not eager.compiled and next(fast.phi.parameters()).dtype == float64
    assert fast.opt_phi.steps[0].dtype == torch.float32
    assert float(fast.opt_field.steps[0]) == 3 * 3 and float(fast.opt_phi.steps[0]) == 3
    tol = torch.finfo(torch.float64).eps * 64 * 16 * 3 * 2          # ~1.4e-12
    assert torch.allclose(j_fast, j_eager, atol=tol, rtol=tol)
    assert_same(state(fast), state(eager), atol=tol, rtol=tol)
    # it acts, on the weights; J, the objective, is reported without it
    plain, _ = setup(m, runs=2, cond_dim=1, steep=30.0)
    assert torch.allclose(plain.step(data), j_fast[0], atol=tol, rtol=tol)
    assert not torch.allclose(next(plain.phi.parameters()), next(fast.phi.parameters()), atol=1e-6)


def _broken(*args, **kwargs):
    raise RuntimeError("no C++ compiler found")


@pytest.mark.parametrize("which", ["both", "phi-step"])
def test_a_failed_compile_trains_eagerly(monkeypatch, caplog, which):
    """A compile failing on a step's first call (the U-step's, or the phi-step's after the U-step
    compiled) leaves the trainer eager from then on: the eager numbers, a warning."""
    steps = (_broken, _broken) if which == "both" else (compiled.u_step, _broken)
    monkeypatch.setattr("otm.transport.trainer.compiled_steps", lambda device_type: steps)
    eager, data = setup(Circle())
    fallback, _ = setup(Circle(), compile=True)
    assert fallback.compiled
    with caplog.at_level(logging.WARNING, logger="otm.transport.trainer"):
        fallback.step(data)
    eager.step(data)
    assert not fallback.compiled
    assert "torch.compile failed (RuntimeError: no C++ compiler found); training eagerly" in caplog.text
    assert_same(state(fallback), state(eager), atol=0, rtol=0)
    fallback.step(data)  # eager from now on
    eager.step(data)
    assert_same(state(fallback), state(eager), atol=0, rtol=0)


def test_compile_setting():
    assert resolve_compile("auto", AUTO_FROM_ITERATIONS) and not resolve_compile("auto", AUTO_FROM_ITERATIONS - 1)
    assert resolve_compile(True, 1) and not resolve_compile(False, 10 ** 6)
    assert TrainConfig(compile="auto").check().compile == "auto"
    with pytest.raises(ConfigError, match=r"compile='yes': allowed: true, false, auto"):
        TrainConfig(compile="yes").check()


@pytest.mark.slow
def test_otm_train_compiled_equals_eager_and_auto_skips_short_runs(workdir):
    """`otm train compile=true` (float32, the shipped C++-wrapper path) against the default, which
    leaves a 20-iteration run eager: the same objective and the same maps' metrics."""
    metrics = {}
    for setting in ("true", None):
        run_dir = workdir / str(setting)
        # one residual block: the same kernels to generate, half the graph to compile
        extra = ["network.blocks=1", *([f"compile={setting}"] if setting else [])]
        proc = run_otm(["train", *TINY, *extra, f"hydra.run.dir={run_dir}"], cwd=workdir)
        metrics[setting] = json.loads((run_dir / "metrics.json").read_text())
        assert ("training steps through torch.compile" in proc.stderr + proc.stdout) is (setting == "true")
    fast, eager = metrics["true"], metrics[None]
    assert fast["compiled"] is True and eager["compiled"] is False
    assert fast["final_objective"] == pytest.approx(eager["final_objective"], rel=1e-3, abs=1e-4)
    for key in ("ed_forward", "ed_backward", "cost_forward", "cost_backward"):
        assert fast[key] == pytest.approx(eager[key], rel=1e-2, abs=1e-4), key
