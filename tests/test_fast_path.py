"""otm's fast training path computes what the plain eager reference loop (benchmarks/reference.py) computes.

Same weights, same inputs: the same network outputs, objective and gradients; K stacked runs
give each run exactly what it gets alone. (Speed is measured by `make bench`, not here.)
"""

import sys
from pathlib import Path

import pytest
import torch

from otm.manifolds import SE2, SO3, Circle
from otm.networks import Potential, VectorField
from otm.transport.objective import dual_objective, inner_objective
from otm.settings import OptimizerSettings
from otm.transport.trainer import TrainData, Trainer

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from benchmarks import reference  # noqa: E402

MANIFOLDS = [Circle(), SE2(), SO3()]


def pair(m, seed=0, runs=1, gain=5.0):
    """Reference (phi, U) with random weights and otm nets holding the same weights (run 0 of `runs`)."""
    torch.manual_seed(seed)
    ref_phi = reference.Net(m, 1, width=16, blocks=2, input_gain=gain)
    ref_u = reference.Net(m, m.tangent_dim, width=16, blocks=2, input_gain=gain)
    phi = Potential(m, width=16, blocks=2, input_gain=gain, runs=runs)
    field = VectorField(m, width=16, blocks=2, input_gain=gain, runs=runs)
    phi.body.load_linear(ref_phi.linears())
    field.body.load_linear(ref_u.linears())
    return ref_phi, ref_u, phi, field


def grads(loss, nets):
    params = [p for n in nets for p in n.parameters()]
    return torch.autograd.grad(loss, params, allow_unused=True)


@pytest.mark.parametrize("m", MANIFOLDS, ids=lambda m: m.name)
def test_objective_and_gradients_match_the_reference(m):
    ref_phi, ref_u, phi, field = pair(m)
    g = torch.Generator().manual_seed(1)
    p, q = m.random_uniform(64, g), m.random_uniform(64, g)
    j_ref, inner_ref = reference.objective_terms(m, ref_phi, ref_u, p, q)
    j = dual_objective(m, phi, field, p, q)
    assert torch.allclose(j, j_ref, atol=1e-6, rtol=1e-5)
    assert torch.allclose(inner_objective(m, phi, field, q), inner_ref, atol=1e-6, rtol=1e-5)
    # gradients of J with respect to every weight; otm's (runs, in, out) layout vs nn.Linear's (out, in)
    g_ref = grads(j_ref, [ref_phi, ref_u])
    g_ref = dict(zip([id(p) for n in (ref_phi, ref_u) for p in n.parameters()], g_ref))
    g_otm = dict(zip([id(p) for n in (phi, field) for p in n.parameters()], grads(j, [phi, field])))
    for net, ref_net in ((phi, ref_phi), (field, ref_u)):
        for (w, b), lin in zip(net.body.layers(), ref_net.linears(), strict=True):
            assert torch.allclose(g_otm[id(w)][0], g_ref[id(lin.weight)].T, atol=1e-6, rtol=1e-4)
            assert torch.allclose(g_otm[id(b)][0, 0], g_ref[id(lin.bias)], atol=1e-6, rtol=1e-4)


def copy_run(stacked, single, i):
    """Run i of a stacked network := the single-run network's weights."""
    with torch.no_grad():
        for ps, p1 in zip(stacked.parameters(), single.parameters(), strict=True):
            ps[i].copy_(p1[0])


def same_run(stacked, single, i, atol=1e-6):
    return all(torch.allclose(ps[i], p1[0], atol=atol)
               for ps, p1 in zip(stacked.parameters(), single.parameters(), strict=True))


@pytest.mark.parametrize("m", MANIFOLDS, ids=lambda m: m.name)
def test_stacked_runs_match_runs_alone(m):
    """K = 3 stacked runs: outputs and per-run gradients equal those of each run's own network."""
    k = 3
    singles = [pair(m, seed=s)[2:] for s in range(k)]
    torch.manual_seed(0)
    phi = Potential(m, width=16, blocks=2, input_gain=5.0, runs=k)
    field = VectorField(m, width=16, blocks=2, input_gain=5.0, runs=k)
    for i, (p1, f1) in enumerate(singles):
        copy_run(phi, p1, i)
        copy_run(field, f1, i)
    g = torch.Generator().manual_seed(2)
    p = torch.stack([m.random_uniform(32, g) for _ in range(k)])
    q = torch.stack([m.random_uniform(32, g) for _ in range(k)])
    j = dual_objective(m, phi, field, p, q)  # (k,)
    assert j.shape == (k,)
    g_all = grads(j.sum(), [phi, field])
    for i, (p1, f1) in enumerate(singles):
        j1 = dual_objective(m, p1, f1, p[i], q[i])
        assert torch.allclose(j[i], j1, atol=1e-6, rtol=1e-5)
        for g_stacked, g_single in zip(g_all, grads(j1, [p1, f1]), strict=True):
            assert torch.allclose(g_stacked[i], g_single[0], atol=1e-6, rtol=1e-4)


def test_stacked_trainer_steps_each_run_as_if_alone():
    """Each run of a two-run trainer moves exactly as a single-run trainer (same start, fed the same
    batches) does: Adam on the stacked weights is the runs' own Adams side by side."""
    m = Circle()
    s = OptimizerSettings(iterations=5, inner_steps=2, batch_size=8, phi_batch_size=12, schedule="constant",
                          lr_final=1e-3)
    g = torch.Generator().manual_seed(0)
    x = torch.stack([m.random_uniform(50, g), m.random_uniform(50, g)])
    y = torch.stack([m.random_uniform(50, g), m.random_uniform(50, g)])
    torch.manual_seed(3)
    stacked = Trainer(m, Potential(m, width=8, blocks=1, runs=2), VectorField(m, width=8, blocks=1, runs=2), s)
    singles = []
    for i in range(2):
        phi, field = Potential(m, width=8, blocks=1), VectorField(m, width=8, blocks=1)
        with torch.no_grad():
            for net, source in ((phi, stacked.phi), (field, stacked.field)):
                for p1, ps in zip(net.parameters(), source.parameters(), strict=True):
                    p1[0].copy_(ps[i])
        singles.append(Trainer(m, phi, field, s))
    data = TrainData(p=x, q=y)
    for _ in range(3):
        state = stacked.generator.get_state()
        stacked.step(data)
        for i, tr in enumerate(singles):
            # replay the stacked trainer's index draws and keep run i's rows
            gen = torch.Generator().set_state(state)
            idx = [torch.randint(50, (s.inner_steps, 2, s.batch_size), generator=gen)[:, i],
                   torch.randint(50, (2, s.phi_batch_size), generator=gen)[i],
                   torch.randint(50, (2, s.phi_batch_size), generator=gen)[i]]
            tr._indices = _replay(idx)
            tr.step(TrainData(p=x[i], q=y[i]))
    for i, tr in enumerate(singles):
        assert same_run(stacked.phi, tr.phi, i) and same_run(stacked.field, tr.field, i)
    assert not same_run(stacked.field, singles[1].field, 0)  # the two runs did move apart


def _replay(draws):
    it = iter(draws)

    def indices(n, *shape):
        return next(it).reshape(*shape[:-1], 1, shape[-1])
    return indices


def test_adam_update_matches_torch_adam():
    """The training steps' one Adam (compiled.adam_update, with the trainer's state holder) steps as
    torch.optim.Adam does, per tensor, whatever the tensors' shapes."""
    from otm.transport.compiled import adam_update
    from otm.transport.trainer import AdamState

    torch.manual_seed(0)
    mine = [torch.randn(3, 4), torch.randn(1, 1, 5), torch.randn(())]
    ref = [torch.nn.Parameter(p.clone()) for p in mine]
    state = AdamState(mine, betas=(0.9, 0.99))
    opt = torch.optim.Adam(ref, lr=1e-2, betas=(0.9, 0.99))
    lr = torch.tensor(1e-2)
    for k in range(5):
        targets = [torch.randn_like(p) for p in mine]
        grads = [2 * (p - t) for p, t in zip(mine, targets)]
        adam_update(mine, grads, *state.tensors(), lr, state.beta1, state.beta2, state.eps)
        opt.zero_grad()
        sum(((p - t) ** 2).sum() for p, t in zip(ref, targets)).backward()
        opt.step()
        for a, b in zip(mine, ref, strict=True):
            assert torch.allclose(a, b, atol=1e-6), k
    assert all(s.dtype == torch.float32 and float(s) == 5 for s in state.steps)
    assert torch.allclose(state.exp_avg_sq[0], opt.state[ref[0]]["exp_avg_sq"], atol=1e-7)
