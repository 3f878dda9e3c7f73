"""`otm train`: learn the OT map between two distributions on a manifold (eq. max-min-OT)."""

from __future__ import annotations

import numpy as np

from otm.rundir import HISTORY, RunDir
from otm.settings import TrainConfig

NAME = "train"
DESCRIPTION = "learn an optimal transport map between two distributions (eq. max-min-OT)"
SETTINGS = TrainConfig
KEY_METRIC = "ed_forward_ratio"
#: overrides a resumed run may change: train on to more iterations
EXTENDABLE = ("optimizer.iterations",)
#: the config groups this command composes
GROUPS = ("manifold", "distribution", "network", "optimizer", "experiment")


def execute(settings: TrainConfig, run: RunDir, resume: bool = False) -> dict:
    """Train (or continue) in ``run``: checkpoint.pt, samples.npz, history.json, the plots; returns the
    numbers of metrics.json (the task writes it last, so a finished status means every file is there)."""
    from otm.plots import plot_transport
    from otm.transport.experiment import train_transport

    result = train_transport(settings, run.checkpoint, resume)
    np.savez(run.file("samples.npz"), **result.samples)
    run.write_json(HISTORY, result.history)
    plot_transport(result.manifold, result.samples, run.path,
                   title=settings.title or f"OT on {type(result.manifold).__name__}")
    return result.numbers
