"""scripts/filter_budget.py: budget points pooled from runs, and the verdict on who is ahead at OT's budgets."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
from filter_budget import FIFTH, BudgetCase, points, runs_of, verdict  # noqa: E402


def _run(n: int, filters: dict[str, tuple[float, float]], seed: int = 0) -> dict:
    """A metrics.json of one run: filter -> (seconds a run, the per-run squared errors' level)."""
    rng = np.random.default_rng(seed)
    summary, compute = {}, {}
    for f, (sec, mse) in filters.items():
        summary[f] = {"angle_rmse": {"per_run": list(mse * (1 + 0.05 * rng.standard_normal(40)))}}
        compute[f] = {"wall_s_per_run": sec, "propagations": 10 * n, "readings": 10 * n, "likelihoods": 0}
    return {"particles": n, "setups": {"default": {"summary": summary, "compute": compute}}}


CASE = BudgetCase("test", [], "angle", None, [0], [], iterations=(300, 300))


def test_points_pool_each_filter_and_keep_the_fifth_iterations_apart():
    results = {"n100_seed0": _run(100, {"sir": (0.01, 1.0), "ot": (1.0, 0.5)}),
               "n1000_seed0": _run(1000, {"sir": (0.1, 0.8), "ot": (3.0, 0.4)}),
               "n1000_fifth_seed0": _run(1000, {"ot": (0.6, 0.7)})}
    curves = points(CASE, results)
    assert set(curves) == {"sir", "ot", FIFTH}
    assert [p["particles"] for p in curves["sir"]] == [100, 1000]
    assert [p["seconds"] for p in curves["ot"]] == [1.0, 3.0]          # cheapest first
    assert curves[FIFTH][0]["seconds"] == 0.6
    v, lo, hi = curves["sir"][0]["error"]
    assert lo < v < hi and abs(v - 1.0) < 0.05                          # the root of the pooled mean square


def test_verdict_says_ot_ahead_only_over_the_range_where_its_interval_is_below_the_best_sir():
    ahead = {"n1_seed0": _run(1000, {"sir": (0.05, 1.0), "ot": (1.0, 0.25)}),
             "n2_seed0": _run(10_000, {"sir": (0.5, 0.9), "ot": (10.0, 0.2)}),
             "n3_seed0": _run(100_000, {"sir": (20.0, 0.5)})}
    said = verdict(CASE, points(CASE, ahead))
    # from OT's cheapest run to the costliest SIR run: past 20 s no SIR was measured
    assert said.startswith("**OT lies below the best SIR over a 20x range") and "from 1 s to 20 s" in said
    # a SIR run that catches up ends the range; one OT run can hold a range alone
    caught = {**ahead, "n3_seed0": _run(100_000, {"sir": (4.0, 0.22)}),
              "n4_seed0": _run(10 ** 6, {"sir": (20.0, 0.21)})}
    said = verdict(CASE, points(CASE, caught))
    assert said.startswith("**OT lies below the best SIR over a 4x range") and "from 1 s to 4 s" in said
    short = {"n1_seed0": _run(1000, {"sir": (0.05, 1.0), "ot": (1.0, 0.25)}),
             "n2_seed0": _run(10_000, {"sir": (2.0, 0.24)})}
    assert "a 2x range, from 1 s to 2 s" in verdict(CASE, points(CASE, short))
    behind = {"n1_seed0": _run(1000, {"sir": (0.05, 0.3), "ot": (1.0, 1.0)}),
              "n2_seed0": _run(10_000, {"sir": (0.5, 0.2), "ot": (10.0, 0.9)})}
    said = verdict(CASE, points(CASE, behind))
    assert said.startswith("OT's curve does not lie below") and "(nowhere)" in said
    assert "SIR (ESS < N/2) is ahead" in said


def test_every_run_of_a_case_is_on_the_same_seed_and_the_fifth_divides_the_iterations():
    case = BudgetCase("t", ["model=torus_dynamic"], "angle", None, [1000, 1001],
                      [(100, ["sir"]), (1000, ["ot", "sir"])], iterations=(300, 300))
    runs = runs_of(case)
    assert len(runs) == 2 * 3
    fifth = [args for name, args in runs if "fifth" in name]
    assert all("filter.iterations_first=60" in a and "optimizer.iterations=60" in a for a in fifth)
    assert {a[1] for _, a in runs} == {"seed=1000", "seed=1001"}
