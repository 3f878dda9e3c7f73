"""scripts/update_cost.py: per run-update costs pooled from runs, and the verdict against the replaced recipe."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
from update_cost import Case, rows, verdict  # noqa: E402

CASE = Case("test", [], "known", [0, 1], before=[], filters=["ot", "gaussian", "exact"],
            metrics=[("angle_rmse", "angle RMSE", True), ("ed_over_floor", "ED / floor", False)], change="")


def _run(filters: dict[str, tuple[float, float, float]], seed: int, updates: int = 20) -> dict:
    """A metrics.json of one seed (10 simulations): filter -> (seconds a run, mean square angle error, ED / floor)."""
    rng = np.random.default_rng(seed)
    summary, compute, diagnostics = {}, {}, {}
    for f, (sec, mse, ed) in filters.items():
        summary[f] = {"angle_rmse": {"per_run": list(mse * (1 + 0.1 * rng.standard_normal(10)))},
                      "ed_over_floor": {"per_run": list(ed * (1 + 0.1 * rng.standard_normal(10)))}}
        compute[f] = {"wall_s_per_run": sec, "propagations": 1e6, "readings": 1e6, "likelihoods": 0}
        diagnostics[f] = {"updates": updates, "gaussian_kept": 0.25}
    return {"simulations": 10, "setups": {"known": {"summary": summary, "compute": compute,
                                                    "diagnostics": diagnostics}}}


def test_costs_per_run_update_pool_the_seeds_and_the_verdict_reads_the_intervals():
    results = {"before": [_run({"ot": (8.0, 0.2, 10.0)}, s) for s in (0, 1)],
               "after": [_run({"ot": (1.0 + s, 0.2, 5.0), "gaussian": (0.3, 0.2, 5.0)}, s) for s in (0, 1)]}
    lines, numbers = rows(CASE, results)
    assert len(lines) == 2 + 3                                   # header, rule, before, after, the Gaussian map
    after = numbers["after/ot"]
    assert after["s_per_run"] == 1.5 and after["s_per_run_update"] == 1.5 / 20   # both seeds' runs, pooled
    v, lo, hi = after["angle_rmse"]
    assert lo < v < hi and abs(v - 0.2 ** 0.5) < 0.02           # the root of the pooled mean square
    text = verdict(CASE, numbers)
    assert "(5.3x less)" in text
    assert "angle RMSE" in text and "within the replaced recipe's interval" in text
    assert "below the replaced recipe's interval" in text.split("ED / floor: ")[1]
    assert "adds nothing measurable" in text
