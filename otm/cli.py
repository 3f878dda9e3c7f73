"""The `otm` command: `otm train ...` and `otm filter ...`, each a Hydra application."""

from __future__ import annotations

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


def _say(level: int, msg: str) -> None:
    """Write msg to the run's log file and, once, as one line on stderr (not via the console log)."""
    record = log.makeRecord(log.name, level, __file__, 0, msg, None, None)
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


def _write_failure(out_dir: Path, command: str, error: Exception) -> None:
    """metrics.json of a run that stopped on a numerical fault."""
    import json

    iteration = getattr(error, "iteration", None)
    (out_dir / "metrics.json").write_text(json.dumps(
        {"status": "failed", "command": command, "error": str(error), "iteration": iteration,
         "checkpoint": str(out_dir / "checkpoint.pt") if (out_dir / "checkpoint.pt").exists() else None},
        indent=2) + "\n")


def _explicit_run_dir(args: list[str]) -> Path | None:
    """hydra.run.dir=... from the command line (the last one), for a single run."""
    dirs = [a.split("=", 1)[1] for a in args if a.startswith("hydra.run.dir=")]
    return Path(dirs[-1]).expanduser() if dirs and not {"-m", "--multirun"} & set(args) else None


def _task(command: str):
    def task(cfg) -> float | None:
        from hydra.core.hydra_config import HydraConfig

        from otm.config import ConfigError
        from otm.transport.checkpoint import CheckpointError
        from otm.transport.trainer import NumericalFault, TrainingInterrupted

        out_dir = Path(HydraConfig.get().runtime.output_dir)
        # a timestamped folder taken within the same second (explicit folders are refused in main)
        taken = None if cfg.get("resume") else _taken(out_dir, command)
        if taken:
            _say(logging.ERROR, f"error: {taken}")
            sys.exit(EXIT_USAGE)
        try:
            if command == "train":
                from otm.transport.run import run_training

                numbers = run_training(cfg, out_dir)
                return numbers.get("ed_forward_ratio")
            from otm.filtering.run import run_filter

            numbers = run_filter(cfg, out_dir)
            return numbers.get("key_metric")
        except (ConfigError, CheckpointError) as e:
            _say(logging.ERROR, f"error: {e}")
            sys.exit(EXIT_USAGE)
        except TrainingInterrupted as e:
            _say(logging.WARNING, f"{e}; checkpoint saved. Resume with: otm {command} resume={out_dir}")
            sys.exit(128 + e.signum)
        except NumericalFault as e:
            kept = (f"the last good checkpoint is kept in {out_dir}" if (out_dir / "checkpoint.pt").exists()
                    else "no checkpoint had been written yet")
            _say(logging.ERROR, f"{e}; {kept}; the failure is recorded in {out_dir / 'metrics.json'}")
            _write_failure(out_dir, command, e)
            sys.exit(1)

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
    resuming = any(a.startswith("resume=") for a in args)
    args = _resume_overrides(args)
    explicit = None if resuming else _explicit_run_dir(args)
    taken = _taken(explicit, command) if explicit is not None else None
    if taken:
        _fail(taken)  # before Hydra writes its .hydra/ files over the earlier run's
    import hydra

    sys.argv = [f"otm-{command}", *args]
    hydra.main(config_path=str(CONF_DIR), config_name=command, version_base="1.3")(_task(command))()


if __name__ == "__main__":
    main()
