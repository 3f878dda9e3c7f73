"""`otm filter`: sample posteriors with conditional transport maps (eq. max-min-OT-FPF)."""

from __future__ import annotations

from otm.rundir import RunDir
from otm.settings import FilterConfig

NAME = "filter"
DESCRIPTION = "sample posteriors with conditional transport maps (eq. max-min-OT-FPF)"
SETTINGS = FilterConfig
KEY_METRIC = "key_metric"
#: overrides a resumed run may change: train a static map on, add simulations or setups to a dynamic run
EXTENDABLE = ("optimizer.iterations", "filter.simulations", "filter.u_assumed.*")
#: the config groups this command composes
GROUPS = ("model", "network", "optimizer", "experiment")


def execute(settings: FilterConfig, run: RunDir, resume: bool = False) -> dict:
    """Run (or continue) the filtering example in ``run``: its arrays and plots; returns the numbers of
    metrics.json (the task writes it last)."""
    from otm.filtering.run import run_filter

    return run_filter(settings, run, resume)
