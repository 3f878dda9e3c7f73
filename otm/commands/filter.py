"""`otm filter`: sample posteriors with conditional transport maps (eq. max-min-OT-FPF)."""

from __future__ import annotations

from otm.rundir import RunDir
from otm.settings import FilterConfig

NAME = "filter"
DESCRIPTION = "sample posteriors with conditional transport maps (eq. max-min-OT-FPF)"
SETTINGS = FilterConfig
KEY_METRIC = "key_metric"
#: the config groups this command composes
GROUPS = ("model", "network", "optimizer", "experiment")


def execute(settings: FilterConfig, run: RunDir, resume: bool = False) -> dict:
    """Run (or continue) the filtering example in ``run``: its arrays, plots and metrics.json."""
    from otm.filtering.run import run_filter

    numbers = run_filter(settings, run, resume)
    run.finish(numbers)
    return numbers
