"""The `otm` command: `otm train ...` and `otm filter ...`, each a Hydra application."""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path

CONF_DIR = Path(__file__).resolve().parent.parent / "conf"
_DESCRIPTIONS = {
    "train": "learn an optimal transport map between two distributions (eq. max-min-OT)",
    "filter": "sample posteriors with conditional transport maps (eq. max-min-OT-FPF)",
}
#: commands whose top-level config exists in conf/
COMMANDS = {k: v for k, v in _DESCRIPTIONS.items() if (CONF_DIR / f"{k}.yaml").is_file()}
EXIT_USAGE = 2

log = logging.getLogger("otm")


def _groups() -> str:
    lines = []
    for group in sorted(p for p in CONF_DIR.iterdir() if p.is_dir() and p.name not in ("hydra",)):
        opts = sorted(f.stem for f in group.glob("*.yaml"))
        lines.append(f"  {group.name:<13} {', '.join(opts)}")
    return "\n".join(lines)


def usage() -> str:
    cmds = "\n".join(f"  {k:<8} {v}" for k, v in COMMANDS.items())
    return (f"usage: otm <command> [group=option ...] [key=value ...] [-m] [--cfg job] [--help]\n\n"
            f"commands:\n{cmds}\n\nconfig groups (in {CONF_DIR}):\n{_groups()}\n\n"
            f"`otm <command> --help` shows the composed config; `otm train --cfg job` prints it.\n")


def _fail(msg: str) -> None:
    sys.stderr.write(f"otm: error: {msg}\n")
    sys.exit(EXIT_USAGE)


def _say(level: int, msg: str, exc_info=None) -> None:
    """Write msg to the run's log file and, once, as one line on stderr (not via the console log)."""
    if isinstance(exc_info, BaseException):
        exc_info = (type(exc_info), exc_info, exc_info.__traceback__)
    record = log.makeRecord(log.name, level, __file__, 0, msg, None, exc_info)
    for handler in logging.getLogger().handlers:
        if isinstance(handler, logging.FileHandler):
            handler.handle(record)
    sys.stderr.write(f"otm: {msg}\n")


def _resume_overrides(args: list[str]) -> list[str]:
    """Turn `resume=DIR` into DIR's original overrides, run in DIR itself."""
    resume = [a for a in args if a.startswith("resume=")]
    if not resume:
        return args
    run_dir = Path(resume[-1].split("=", 1)[1]).expanduser()
    overrides_file = run_dir / ".hydra" / "overrides.yaml"
    if not overrides_file.is_file():
        _fail(f"resume={run_dir}: not a run folder (no .hydra/overrides.yaml)")
    if not (run_dir / "checkpoint.pt").is_file():
        _fail(f"resume={run_dir}: no checkpoint.pt to resume from")
    from omegaconf import OmegaConf

    previous = [o for o in OmegaConf.load(overrides_file) if not str(o).startswith(("resume=", "hydra.run.dir="))]
    rest = [a for a in args if not a.startswith("resume=")]
    return [*previous, *rest, f"resume={run_dir.resolve()}", f"hydra.run.dir={run_dir.resolve()}"]


#: files that mark a folder as holding a run (a new run never writes into it without resume=)
_RUN_FILES = ("checkpoint.pt", "metrics.json")


def _taken(run_dir: Path, command: str) -> str | None:
    """Why run_dir cannot take a new run (it holds one already), or None."""
    found = next((f for f in _RUN_FILES if (run_dir / f).exists()), None)
    if found is None:
        return None
    return (f"{run_dir} already holds a run ({found}); continue it with `otm {command} resume={run_dir}` "
            f"or choose another hydra.run.dir")


def _interrupted(run_dir: Path) -> dict | None:
    """The status of an interrupted run in run_dir, or None.

    Interrupted: checkpoint.pt is there and metrics.json is not, or holds ``"status": "interrupted"``
    (written when a run stops on SIGINT/SIGTERM); ``{}`` when there is no metrics.json.
    """
    if not (run_dir / "checkpoint.pt").is_file():
        return None
    metrics = run_dir / "metrics.json"
    if not metrics.exists():
        return {}
    try:
        state = json.loads(metrics.read_text())
    except (OSError, ValueError):
        return None
    return state if isinstance(state, dict) and state.get("status") == "interrupted" else None


def _override_map(lines) -> dict[str, str] | None:
    """Task overrides as key -> value (Hydra's own parser; hydra.* and resume= left out), None if unparsable."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    try:
        parsed = OverridesParser.create().parse_overrides([str(x) for x in lines])
    except Exception:  # a syntax error: Hydra reports it when it composes the config
        return None
    return {o.get_key_element(): o.get_value_element_as_str() for o in parsed
            if not o.is_hydra_override() and o.key_or_group != "resume"}


def _command_overrides(args: list[str]) -> list[str] | None:
    """The overrides of an `otm <command>` argument list (without -m, --cfg and other flags)."""
    from hydra._internal.utils import get_args_parser

    try:
        return list(get_args_parser().parse_args(args).overrides)
    except SystemExit:  # a bad flag: Hydra reports it
        return None


def _difference(before: dict[str, str], now: dict[str, str]) -> str:
    """The overrides that differ, e.g. ``seed=5 here, seed=0 in the run``."""
    parts = []
    for k in dict.fromkeys([*before, *now]):
        if before.get(k) == now.get(k):
            continue
        if k not in now:
            parts.append(f"{k}={before[k]} in the run, not here")
        elif k not in before:
            parts.append(f"{k}={now[k]} here, not in the run")
        else:
            parts.append(f"{k}={now[k]} here, {k}={before[k]} in the run")
    return "; ".join(parts)


def _previous_overrides(run_dir: Path, state: dict) -> dict[str, str] | None:
    """The overrides that started the run in run_dir: its interrupted status, else .hydra/overrides.yaml."""
    if isinstance(state.get("overrides"), list):
        return _override_map(state["overrides"])
    saved = run_dir / ".hydra" / "overrides.yaml"
    if not saved.is_file():
        return None
    from omegaconf import OmegaConf

    return _override_map(OmegaConf.load(saved))


def _refuse_explicit(run_dir: Path, command: str, args: list[str]) -> str | None:
    """Why `otm command args` may not run in the explicit run_dir, or None.

    A folder holding an interrupted run is taken over (the task resumes it) when the overrides are the
    same; a finished or failed run, or other overrides, are refused.
    """
    taken = _taken(run_dir, command)
    if taken is None:
        return None
    state = _interrupted(run_dir)
    if state is None:
        return taken
    before, now = _previous_overrides(run_dir, state), _command_overrides(args)
    now = None if now is None else _override_map(now)
    if before is None or now is None:
        return taken
    diff = _difference(before, now)
    if diff:
        return (f"{run_dir} holds an interrupted run with other overrides ({diff}); rerun its own command "
                f"to resume it, continue it with `otm {command} resume={run_dir}`, or choose another "
                f"hydra.run.dir")
    return None


#: the explicit run folder main() checked (same overrides as the interrupted run it holds)
_checked_dir: Path | None = None


class _Refused(Exception):
    """The run folder holds another run: nothing is written there."""


def _write_failure(out_dir: Path, command: str, error: Exception) -> None:
    """metrics.json of a run that stopped on an error (a numerical fault, or any error of a sweep job)."""
    iteration = getattr(error, "iteration", None)
    known = _is_usage(error) or iteration is not None  # otm's own errors say what happened
    message = str(error) if known else f"{type(error).__name__}: {error}"
    (out_dir / "metrics.json").write_text(json.dumps(
        {"status": "failed", "command": command, "error": message, "iteration": iteration,
         "checkpoint": str(out_dir / "checkpoint.pt") if (out_dir / "checkpoint.pt").exists() else None},
        indent=2) + "\n")


def _write_interrupted(out_dir: Path, command: str, error, overrides: list[str]) -> None:
    """metrics.json of a run stopped by a signal: the same command (same overrides) resumes it."""
    (out_dir / "metrics.json").write_text(json.dumps(
        {"status": "interrupted", "command": command, "error": str(error), "iteration": error.iteration,
         "signal": error.signum,
         "checkpoint": str(out_dir / "checkpoint.pt") if (out_dir / "checkpoint.pt").exists() else None,
         "overrides": overrides}, indent=2) + "\n")


def _is_usage(error: Exception) -> bool:
    from otm.config import ConfigError
    from otm.transport.checkpoint import CheckpointError

    return isinstance(error, (ConfigError, CheckpointError, _Refused))


def _explicit_run_dir(args: list[str]) -> Path | None:
    """hydra.run.dir=... from the command line (the last one), for a single run."""
    dirs = [a.split("=", 1)[1] for a in args if a.startswith("hydra.run.dir=")]
    return Path(dirs[-1]).expanduser() if dirs and not {"-m", "--multirun"} & set(args) else None


def _take_over(cfg, out_dir: Path, command: str, multirun: bool, overrides: list[str]) -> None:
    """Before a run that was not given resume=: resume an interrupted run in out_dir (same overrides)
    by setting cfg.resume, refuse a folder that holds any other run, else do nothing."""
    state = _interrupted(out_dir)
    taken = _taken(out_dir, command)
    if state is None:
        if taken:
            raise _Refused(taken)
        return
    how = "checkpoint.pt, same overrides"
    if isinstance(state.get("overrides"), list):
        before, now = _override_map(state["overrides"]), _override_map(overrides)
        diff = "overrides unreadable" if before is None or now is None else _difference(before, now)
        if diff:
            raise _Refused(f"{out_dir} holds an interrupted run with other overrides ({diff}); rerun its own "
                           f"command to resume it, or `otm {command} resume={out_dir}`")
    elif multirun:
        # killed without writing its status (a requeued or re-run sweep job): Hydra has rewritten the
        # folder's .hydra/ for this job already, so only the checkpoint's own checks remain
        how = "checkpoint.pt of this job's folder, no metrics.json"
    elif _checked_dir is None or _checked_dir.resolve() != out_dir.resolve():
        # a timestamped folder taken within the same second: its overrides are not known any more
        raise _Refused(taken)
    cfg.resume = str(out_dir)
    _say(logging.INFO, f"resuming the interrupted run in {out_dir} ({how})")


def _run(command: str, cfg, out_dir: Path) -> float | None:
    if command == "train":
        from otm.transport.run import run_training

        return run_training(cfg, out_dir).get("ed_forward_ratio")
    from otm.filtering.run import run_filter

    return run_filter(cfg, out_dir).get("key_metric")


def _task(command: str):
    def task(cfg) -> float | None:
        """One run. Single run: a usage error exits 2, a numerical fault 1, a signal 128 + its number.
        Sweep job (-m): an error is recorded in the job's metrics.json and the task returns None, so the
        other jobs still run and the sweep's summary lists it; a signal still stops the sweep."""
        from hydra.core.hydra_config import HydraConfig
        from hydra.types import RunMode

        from otm.transport.trainer import NumericalFault, TrainingInterrupted

        hc = HydraConfig.get()
        out_dir = Path(hc.runtime.output_dir)
        multirun = hc.mode == RunMode.MULTIRUN
        overrides = [str(o) for o in hc.overrides.task]
        try:
            if not cfg.get("resume"):
                _take_over(cfg, out_dir, command, multirun, overrides)
            return _run(command, cfg, out_dir)
        except TrainingInterrupted as e:
            _write_interrupted(out_dir, command, e, overrides)
            again = ("the same sweep again into its folder" if multirun
                     else f"the same command again with hydra.run.dir={out_dir}")
            _say(logging.WARNING, f"{e}; checkpoint saved. Resume with: otm {command} resume={out_dir} "
                 f"(or {again})")
            sys.exit(128 + e.signum)
        except NumericalFault as e:
            kept = (f"the last good checkpoint is kept in {out_dir}" if (out_dir / "checkpoint.pt").exists()
                    else "no checkpoint had been written yet")
            _say(logging.ERROR, f"{e}; {kept}; the failure is recorded in {out_dir / 'metrics.json'}")
            _write_failure(out_dir, command, e)
            if not multirun:
                sys.exit(1)
        except Exception as e:
            if _is_usage(e):
                _say(logging.ERROR, f"error: {e}")
                if not multirun:
                    sys.exit(EXIT_USAGE)
            elif not multirun:
                raise
            else:
                _say(logging.ERROR, f"error: {type(e).__name__}: {e} (traceback in the job's log)", exc_info=e)
            if not isinstance(e, _Refused):
                _write_failure(out_dir, command, e)
        return None

    return task


def main(argv: list[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        sys.stdout.write(usage())
        return
    command, args = argv[0], argv[1:]
    if command not in COMMANDS:
        _fail(f"unknown command {command!r}; commands: {', '.join(COMMANDS)}\n\n{usage()}")
    if not CONF_DIR.is_dir():
        _fail(f"config folder {CONF_DIR} not found (install with `pip install -e .` from the repository)")
    if {"-m", "--multirun"} & set(args) and any(a.split("=", 1)[0] in ("-c", "--cfg", "-i", "--info")
                                                for a in args):
        # Hydra takes one of -m and --cfg; `otm train -m hydra/launcher=... --cfg hydra` shows the sweep's config
        args = ["hydra.mode=MULTIRUN", *(a for a in args if a not in ("-m", "--multirun"))]
    resuming = any(a.startswith("resume=") for a in args)
    args = _resume_overrides(args)
    explicit = None if resuming else _explicit_run_dir(args)
    refusal = _refuse_explicit(explicit, command, args) if explicit is not None else None
    if refusal:
        _fail(refusal)  # before Hydra writes its .hydra/ files over the earlier run's
    global _checked_dir
    _checked_dir = explicit
    import hydra

    from otm.sweep import forget_last, last_summary

    forget_last()
    sys.argv = [f"otm-{command}", *args]
    hydra.main(config_path=str(CONF_DIR), config_name=command, version_base="1.3")(_task(command))()
    summary = last_summary()
    if summary is not None and summary.not_finished:
        bad = summary.not_finished
        sys.stderr.write(f"otm: {len(bad)} of {len(summary.jobs)} jobs did not finish "
                         f"({', '.join(sorted({j.status for j in bad}))}); see {summary.sweep_dir / 'summary.md'}\n")
        sys.exit(1)


if __name__ == "__main__":
    main()
