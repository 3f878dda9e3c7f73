"""The evaluation protocol's equal-compute accounting (scripts/protocol.py): which N a baseline gets to
match the OT filter's wall time and model simulations."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
from protocol import equal_compute_particles, equal_label  # noqa: E402


def _metrics():
    # 100 particles, 20 ticks: SIR propagates each particle once a tick; ABC-SMC also re-propagates and reads
    return {"particles": 100, "setups": {"s": {"compute": {
        "ot": {"wall_s_per_run": 10.0, "propagations": 5e5, "readings": 1e5},
        "sir": {"wall_s_per_run": 0.1, "propagations": 100 * 20, "readings": 0},
        "abc_smc": {"wall_s_per_run": 0.2, "propagations": 100 * 60, "readings": 100 * 4}}}}}


def test_equal_simulations_divide_ot_s_calls_by_the_baseline_s_own_per_particle():
    # SIR: OT's 6e5 calls over 20 a particle; ABC-SMC: over its 64 a particle, moves and readings included
    assert equal_compute_particles(_metrics(), "s", 20, "sir") == {"time": 11000, "simulations": 30000}
    assert equal_compute_particles(_metrics(), "s", 20, "abc_smc") == {"time": 5500, "simulations": 9375}


def test_equal_rows_are_named_by_their_baseline():
    assert equal_label("sir_equal_time") == "SIR at OT's wall time"
    assert equal_label("abc_smc_equal_simulations") == "ABC-SMC at OT's simulations"
    assert equal_label("abc_smc") is None and equal_label("ot") is None


def test_a_reference_check_reports_its_energy_distance_tick_by_tick():
    from filter_benchmark import per_tick

    def seed(values):
        return {"setups": {"default": {"ed_over_floor": {"gibbs_reference": values}}}}

    line = per_tick([seed({"1": 1.5, "5": 40.0, "20": None}), seed({"1": 2.5, "5": 10.0, "20": 1.0})], "default")
    assert line.endswith("1: 2, 5: 25, 20: 1.")
    assert per_tick([], "default") == ""
