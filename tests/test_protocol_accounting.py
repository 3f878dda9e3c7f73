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


def test_a_baseline_far_past_ot_s_time_reruns_with_fewer_particles(tmp_path, monkeypatch):
    import json

    import protocol

    def fake_run(args, run_dir, log=print):
        n = int(next(a for a in args if a.startswith("filter.particles=")).split("=")[1])
        # the probe's two ticks cost a third of what the full run's ticks cost each (its cost grows with t)
        wall = 1e-4 * n if "filter.steps=2" in args else 3e-3 * n
        m = {"status": "finished", "particles": n, "setups": {"s": {"compute": {
            "abc_smc": {"wall_s_per_run": wall, "propagations": 60.0 * n, "readings": 4.0 * n}}}}}
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / "metrics.json").write_text(json.dumps(m))
        return m

    monkeypatch.setattr(protocol, "run_filter", fake_run)
    only = protocol.run_equal_compute([], _metrics(), "s", 20, tmp_path / "only", "t", baseline="abc_smc",
                                      log=lambda *_: None, kinds=("simulations",))
    # no probe, no equal-time run
    assert list(only) == ["simulations"]
    assert [p.name for p in (tmp_path / "only").iterdir()] == ["t_abc_smc_simulations_9375"]
    out = protocol.run_equal_compute([], _metrics(), "s", 20, tmp_path, "t", baseline="abc_smc", log=lambda *_: None)
    timed = out["time"]
    # the probe's estimate (11,500 particles) ran 3.45x OT's 10 s: rerun at fewer, landing in the window
    assert 0.95 <= timed["wall_ratio"] <= protocol.TIME_OVERSHOOT and timed["wall_ok"]
    assert (tmp_path / "t_abc_smc_time_11500" / "metrics.json").is_file()
    accepted = [p.parent.name for p in tmp_path.glob("t_abc_smc_time_*/protocol.json")]
    assert accepted == [f"t_abc_smc_time_{timed['particles']}"]
    # a rerun keeps the accepted run, not the largest one
    again = protocol.run_equal_compute([], _metrics(), "s", 20, tmp_path, "t", baseline="abc_smc",
                                       log=lambda *_: None)
    assert again["time"]["particles"] == timed["particles"]
    assert out["simulations"]["particles"] == 9375


def test_a_filter_added_to_a_benchmark_after_its_main_run_runs_on_its_own_and_joins_the_rows(tmp_path, monkeypatch):
    import filter_benchmark

    calls = []

    def fake_run(args, run_dir, log=print):
        calls.append((args, run_dir.name))
        return {"setups": {"s": {"summary": {"b": {"x": 1}}, "compute": {"b": {"wall_s_per_run": 2.0}}}}}

    monkeypatch.setattr(filter_benchmark, "run_filter", fake_run)
    main = {"setups": {"s": {"summary": {"a": {"x": 0}}, "compute": {"a": {"wall_s_per_run": 1.0}}}}}
    filter_benchmark._add_missing_filters(main, ["a", "b"], ["seed=1000"], tmp_path / "run", None)
    assert calls == [(["seed=1000", "filter.filters=[b]"], "run_more")]
    assert list(main["setups"]["s"]["summary"]) == ["a", "b"] and main["added_filters"] == ["b"]
    assert main["setups"]["s"]["compute"]["b"]["wall_s_per_run"] == 2.0
    # a main run that has every filter runs nothing more
    filter_benchmark._add_missing_filters(main, ["a", "b"], ["seed=1000"], tmp_path / "run", None)
    assert len(calls) == 1
