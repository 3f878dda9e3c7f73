"""`otm train`: learn the OT map between two distributions on a manifold (eq. max-min-OT)."""

from __future__ import annotations

import numpy as np

from otm.commands.rundir import HISTORY, RunDir
from otm.settings import TrainConfig

NAME = "train"
DESCRIPTION = "learn an optimal transport map between two distributions (eq. max-min-OT)"
SETTINGS = TrainConfig
KEY_METRIC = "ed_forward_ratio"
#: overrides a resumed run may change: train on to more iterations
EXTENDABLE = ("optimizer.iterations",)
#: the config groups this command composes
GROUPS = ("manifold", "distribution", "network", "optimizer", "experiment")


def register_schemas() -> None:
    """`otm train`'s groups are all in its own schema (otm.settings.TrainConfig): nothing to add."""


def help_rows() -> list[tuple[str, list[tuple[str, str, str]]]]:
    """No keys beyond the schema's."""
    return []


def prepare(settings: TrainConfig):
    """The run's manifold, P, Q and device, built and checked (ConfigError before any work)."""
    from otm.transport.pipeline import TransportSetup

    return TransportSetup(settings)


def execute(setup, run: RunDir, resume: bool = False) -> dict:
    """Train (or continue) in ``run``: checkpoint.pt, samples.npz, history.json, the plots; returns the
    numbers of metrics.json (the task writes it last, so a finished status means every file is there)."""
    from otm.transport.pipeline import train_transport

    result = train_transport(setup, run.checkpoint, resume)
    np.savez(run.file("samples.npz"), **result.samples)
    run.write_json(HISTORY, result.history)
    if setup.settings.figures:
        from otm.plots import plot_transport

        plot_transport(result.manifold, result.samples, run.path,
                       title=setup.settings.title or f"OT on {type(result.manifold).__name__}")
    return result.numbers
