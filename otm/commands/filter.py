"""`otm filter`: sample posteriors with conditional transport maps (eq. max-min-OT-FPF).

The library (:mod:`otm.filtering`) builds, checks and runs; this module writes what it returns into
the run folder: metrics.json's numbers (through the task), posterior.npz or trajectories.npz,
history.json or rmse.md, the reference's record (reference.pt, which ``filter.reference_from`` replays in
a later run) and the figures (:mod:`otm.plots.filter_figures`).
"""

from __future__ import annotations

import numpy as np

from pathlib import Path

from otm.commands.rundir import HISTORY, RunDir
from otm.settings import ConfigError, FilterConfig

NAME = "filter"
DESCRIPTION = "sample posteriors with conditional transport maps (eq. max-min-OT-FPF)"
SETTINGS = FilterConfig
KEY_METRIC = "key_metric"
#: overrides a resumed run may change: train a static map on, add simulations or setups to a dynamic run
EXTENDABLE = ("optimizer.iterations", "filter.simulations", "filter.u_assumed.*")
#: the config groups this command composes
GROUPS = ("model", "network", "optimizer", "experiment", "recipe")
#: a dynamic run's record of its reference filter's draws (``filter.reference_from`` replays it)
REFERENCE = "reference.pt"


def register_schemas() -> None:
    """Store every registered model kind's settings under the ``model`` group (``<kind>_schema``), so a
    model YAML that lists its kind's schema first is typed while Hydra composes it."""
    from hydra.core.config_store import ConfigStore

    from otm.filtering import MODELS

    cs = ConfigStore.instance()
    for kind, cls in MODELS.items():
        cs.store(group="model", name=f"{kind}_schema", node=cls.Settings)


def help_rows() -> list[tuple[str, list[tuple[str, str, str]]]]:
    """(heading, rows) of each model kind's own keys, for `otm filter --help` and docs/configuration.md."""
    from otm.filtering import MODELS
    from otm.settings import ModelSettings, describe_subclass

    return [(f"model.kind={kind} ({cls.__module__}.{cls.__name__})",
             [r for r in describe_subclass(cls.Settings, ModelSettings, "model") if r[0] != "model.kind"])
            for kind, cls in MODELS.items()]


def load_reference(value: str) -> dict:
    """The reference record of ``filter.reference_from``: a run folder's reference.pt, or that file."""
    from otm.errors import CheckpointError
    from otm.transport.checkpoint import load_checkpoint

    path = Path(value)
    path = path / REFERENCE if path.is_dir() else path
    if not path.is_file():
        raise ConfigError(f"filter.reference_from={value}: no {REFERENCE} there (a finished dynamic run whose "
                          f"reference filter carries particles writes one)")
    try:
        return load_checkpoint(path)
    except CheckpointError as e:   # a truncated or foreign file
        raise ConfigError(f"filter.reference_from={value}: not a reference record ({e})") from None


def prepare(settings: FilterConfig):
    """The run's model, observation and filters, built and checked, and the reference record it replays
    (ConfigError before any work)."""
    import torch

    from otm.filtering.dynamic import check_replay
    from otm.filtering.setup import FilterSetup

    if settings.threads:
        torch.set_num_threads(settings.threads)
    setup = FilterSetup(settings)
    replay = None
    if settings.dynamic and settings.filter.reference_from is not None:
        replay = load_reference(settings.filter.reference_from)
        check_replay(setup, replay)
    return setup, replay


def execute(prepared, run: RunDir, resume: bool = False) -> dict:
    """Run (or continue) the filtering example in ``run``; write its arrays, tables and figures there;
    return the numbers of metrics.json (the task writes it last)."""
    setup, replay = prepared
    cfg = setup.settings
    if cfg.figures:
        from otm.plots import filter_figures
    run.path.mkdir(parents=True, exist_ok=True)
    title = cfg.title
    if not cfg.dynamic:
        from otm.filtering.static import run_static

        result = run_static(setup, run.checkpoint, resume)
        np.savez(run.file("posterior.npz"), **result.arrays)
        run.write_json(HISTORY, result.history)
        if cfg.figures:
            filter_figures.static_figures(setup.model, run.path, result.arrays, result.modes, cfg.model,
                                          result.extra, title)
        return result.numbers
    from otm.filtering.dynamic import run_dynamic

    result = run_dynamic(setup, run.checkpoint, resume, replay)
    np.savez(run.file("trajectories.npz"), **result.arrays)
    if result.reference_record is not None:
        from otm.transport.checkpoint import save_checkpoint

        save_checkpoint(run.file(REFERENCE), result.reference_record)
    run.file("rmse.md").write_text(rmse_table(result.numbers, setup.model.error_labels))
    if cfg.figures:
        title = title or cfg.model.name
        filter_figures.plot_errors(run.path, np.arange(1, cfg.filter.steps + 1), result.rms_per_tick,
                                   setup.model.error_labels, title)
        filter_figures.sequence_figures(setup.model, run.path, result.arrays, result.numbers["setups"], title)
    return result.numbers


def rmse_table(numbers: dict, labels: dict) -> str:
    """Markdown: the root mean square error of every filter over all ticks and runs, one row per setup and filter."""
    setups = numbers["setups"]
    errors = next(iter(setups.values()))["errors"]
    head = [f"{labels.get(e, (e, '', 1))[0]} RMSE" + (f" ({labels[e][1]})" if labels.get(e, (e, ''))[1] else "")
            for e in errors]
    lines = ["| setup | filter | " + " | ".join(head) + " | time (s) |", "|---|---|" + "---|" * (len(errors) + 1)]
    for name, v in setups.items():
        secs = numbers.get("timing", {}).get("filter_s_per_setup", {}).get(name, {})
        for k, errs in v["rmse"].items():
            t = f"{secs[k]:.1f}" if k in secs else "–"
            lines.append(f"| {name} | {k} | " + " | ".join(f"{errs[e]:.4g}" for e in errors) + f" | {t} |")
    return "\n".join(lines) + (f"\n\n{numbers['simulations']} runs x {numbers['steps']} ticks, "
                               f"{numbers['particles']} particles, seed {numbers['seed']}.\n")
