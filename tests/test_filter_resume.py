"""The filter loop stopped at any tick continues from its state there as if it had never stopped."""

from __future__ import annotations

import pytest
import torch

from otm import stopping
from otm.filtering.filters import reference_of
from otm.filtering import make_filters
from otm.filtering.models import CircleRangeSensor, TorusRangeSensor
from otm.filtering.sequential import FilterLoop, LoopInterrupted


def _loop(filters_fn, sim, model):
    filters = filters_fn()
    gens = {k: torch.Generator().manual_seed(i + 7) for i, k in enumerate(filters)}
    reference = reference_of(filters)
    return FilterLoop(model, sim, filters, gens, prior_seed=3, reference=reference, reference_ticks=[2, 5],
                      record_reference=True)


# the circle's case trains the OT filter (~20 s): the full suite runs it, the edit loop the torus
@pytest.mark.parametrize("stops, case", [pytest.param((1, 4), "circle", marks=pytest.mark.slow),
                                         ((3,), "coupled torus")])
def test_a_loop_stopped_at_a_tick_resumes_to_the_same_numbers(stops, case):
    """Stopped at each tick of ``stops`` in turn, each time resumed from the state the stop left: the
    same numbers as the loop that never stopped (a first update, and a later warm-started one)."""
    # every filter that keeps state between ticks: weights (sir, sir_reg), per-angle weights (sir_product),
    # tempering and proposal scales (smc_reference), the paths (gibbs_reference), the localised prior's draws (abc)
    if case == "circle":
        model = CircleRangeSensor(u_true=0.1)
        names = ["ot", "abc", "sir", "sir_reg", "sir_always", "enkf", "exact"]
    else:
        model = TorusRangeSensor(dim=2, u_true=0.1, coupling=0.3)
        names = ["gibbs_reference", "sir", "sir_product", "enkf", "smc_reference"]   # the stop comes in sir's update
    sim = model.simulate(3, 6, torch.Generator().manual_seed(0))

    def filters():
        return make_filters(names, particles=120, optimizer={"iterations": 5},
                            filter={"iterations_first": 20, "obs_per_particle": 4, "localise": 0.5,
                                    "warm_start": True, "reference_particles": 400, "reference_chains": 60})

    full = _loop(filters, sim, model).run()

    state = None
    for stop_at in stops:
        stopper = _loop(filters, sim, model)
        if state is not None:
            stopper.load_state_dict(state)
        sir = stopper.filters["sir"]

        def update_then_stop(y, update=sir.update, stopper=stopper, stop_at=stop_at):
            update(y)   # a signal arrives while the SIR updates at tick stop_at
            if stopper.tick == stop_at - 1:
                stopping.request()

        sir.update = update_then_stop
        with stopping.stop_on_signals(), pytest.raises(LoopInterrupted) as e:
            stopper.run()
        assert e.value.done == stop_at          # the tick had finished: the state after it
        state = e.value.state
    resumed = _loop(filters, sim, model)
    resumed.load_state_dict(state)
    assert resumed.tick == stops[-1]
    out = resumed.run()
    for k in names:
        assert torch.equal(out.estimates[k], full.estimates[k]), k
        for err, v in full.sq_errors[k].items():
            assert torch.equal(out.sq_errors[k][err], v), (k, err)
        assert out.diagnostics[k] == full.diagnostics[k], k
    for k in full.reference_ed:
        for t in full.reference_ed[k]:
            assert torch.equal(out.reference_ed[k][t], full.reference_ed[k][t]), (k, t)
    # the reference's record (what a later run replays): every tick's draws, the same after the stops
    assert full.reference_draws.shape[:2] == (3, 7)
    assert torch.equal(out.reference_draws, full.reference_draws)


def test_a_stop_inside_an_update_resumes_from_the_start_of_that_tick():
    model = CircleRangeSensor(u_true=0.1)
    sim = model.simulate(2, 4, torch.Generator().manual_seed(1))

    def filters():
        return make_filters(["ot", "sir"], particles=100, optimizer={"iterations": 5},
                            filter={"iterations_first": 30, "obs_per_particle": 4})

    full = _loop(filters, sim, model).run()
    stopper = _loop(filters, sim, model)
    ot = stopper.filters["ot"]
    update = ot.update

    def stopped_inside(y):   # the OT filter's training sees the stop at the third tick
        if stopper.tick == 2:
            stopping.request()
        update(y)

    ot.update = stopped_inside
    with stopping.stop_on_signals(), pytest.raises(LoopInterrupted) as e:
        stopper.run()
    assert e.value.done == 2 and e.value.state["tick"] == 2
    resumed = _loop(filters, sim, model)
    resumed.load_state_dict(e.value.state)
    out = resumed.run()
    for k in ("ot", "sir"):
        assert torch.equal(out.estimates[k], full.estimates[k]), k
