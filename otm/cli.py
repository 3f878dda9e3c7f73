"""The `otm` command: `otm train ...` and `otm filter ...`, each a Hydra application.

This module only reads the command line: the settings live in :mod:`otm.settings`, the configs in
``otm/conf/``, the work in :mod:`otm.commands`.
"""

from __future__ import annotations

import importlib
import os
import sys
from pathlib import Path

from otm.commands.task import EXIT_USAGE, conf_dir

#: command -> its module in otm.commands
COMMANDS = {"train": "otm.commands.train", "filter": "otm.commands.filter"}
#: Hydra's flags that take a value (the next argument, or `--flag=value`)
_VALUE_FLAGS = {"-cp", "--config-path", "-cn", "--config-name", "-cd", "--config-dir", "-c", "--cfg",
                "-p", "--package", "-i", "--info", "--experimental-rerun"}


def _command(name: str):
    return importlib.import_module(COMMANDS[name])


def _groups(only: tuple[str, ...] | None = None) -> str:
    conf = conf_dir()
    lines = []
    for group in sorted(p for p in conf.iterdir() if p.is_dir() and p.name != "hydra"
                        and (only is None or p.name in only)):
        opts = sorted(f.stem for f in group.glob("*.yaml"))
        lines.append(f"  {group.name:<13} {', '.join(opts)}")
    return "\n".join(lines)


def usage() -> str:
    cmds = "\n".join(f"  {k:<8} {_command(k).DESCRIPTION}" for k in COMMANDS)
    return (f"usage: otm <command> [group=option ...] [key=value ...] [-m] [--cfg job] [--help]\n\n"
            f"commands:\n{cmds}\n\nconfig groups (in {conf_dir()}):\n{_groups()}\n\n"
            f"`otm <command> --help` lists every key with its default; `otm train --cfg job` prints the "
            f"composed config;\n`--config-dir DIR` adds your own config folder (its groups and options "
            f"next to the shipped ones).\n")


def command_help(name: str) -> str:
    """`otm <command> --help`: the config groups and every key with its default and meaning."""
    from otm.settings import describe

    cmd = _command(name)
    rows = describe(cmd.SETTINGS)
    sections = cmd.help_rows()
    width = max(len(k) + len(d) for k, d, _ in [*rows, *(r for _, rs in sections for r in rs)]) + 3
    keys = "\n".join(f"  {f'{k}={d}':<{width}} {h}" for k, d, h in rows)
    for heading, section in sections:
        keys += f"\n\n  {heading}:\n" + "\n".join(f"  {f'{k}={d}':<{width}} {h}" for k, d, h in section)
    return (f"otm {name}: {cmd.DESCRIPTION}\n"
            f"usage: otm {name} [group=option ...] [key=value ...] [-m] [--cfg job] [resume=DIR]\n\n"
            f"config groups (in {conf_dir()}):\n{_groups(cmd.GROUPS)}\n\n"
            f"keys (the defaults; a group option or an experiment changes some of them, "
            f"`otm {name} --cfg job` shows the composed values):\n{keys}\n\n"
            f"Outputs go to outputs/YYYY-MM-DD/HH-MM-SS/ (hydra.run.dir=... to change); sweeps (-m) to "
            f"multirun/.\n`otm {name} --hydra-help` shows Hydra's own flags.\n")


def _fail(msg: str) -> None:
    sys.stderr.write(f"otm: error: {msg}\n")
    sys.exit(EXIT_USAGE)


def split_overrides(args: list[str]) -> list[str]:
    """The overrides (key=value, +key=value, ~key) of an argument list, without Hydra's flags."""
    out, skip = [], False
    for a in args:
        if skip:
            skip = False
            continue
        if a.startswith("-"):
            skip = a in _VALUE_FLAGS
            continue
        out.append(a)
    return out


def _value(args: list[str], key: str) -> str | None:
    """The value of the last ``key=value`` among the overrides, or None."""
    values = [a.split("=", 1)[1] for a in split_overrides(args) if a.split("=", 1)[0].lstrip("+") == key]
    return values[-1] if values else None


def _resume_overrides(args: list[str]) -> list[str]:
    """Turn `resume=DIR` into DIR's original overrides (the ones given here replace theirs), run in DIR."""
    from otm.commands.rundir import RunDir, merge_overrides

    resume = _value(args, "resume")
    if resume is None:
        return args
    run = RunDir(Path(resume).expanduser())
    saved = run.saved_overrides()
    if saved is None:
        _fail(f"resume={run.path}: not a run folder (no .hydra/overrides.yaml)")
    previous = [o for o in saved if not o.startswith(("resume=", "hydra.run.dir="))]
    rest = [a for a in args if not a.startswith(("resume=", "hydra.run.dir="))]
    path = run.path.resolve()
    flags = [a for a in rest if a not in split_overrides(rest)]
    return [*flags, *merge_overrides(previous, split_overrides(rest)), f"resume={path}", f"hydra.run.dir={path}"]


#: flags after which Hydra runs nothing (it prints a config, help or completion)
_NO_RUN_FLAGS = {"-c", "--cfg", "-i", "--info", "-sc", "--shell-completion", "--hydra-help", "--version"}


def _claim_run_dir(name: str, args: list[str]):
    """Before Hydra writes anything: the single run's folder, taken (locked) for this process and
    checked against the run it may hold. Returns (args, the RunDir, whether this call created it);
    (args, None, False) when Hydra will run nothing or runs a sweep (each job locks its own folder)."""
    from otm.commands.rundir import RunDir, RunDirError, claim_new

    if any(a.split("=", 1)[0] in _NO_RUN_FLAGS for a in args):
        return args, None, False
    if {"-m", "--multirun"} & set(args):
        if _value(args, "hydra.sweep.dir") is None:
            try:  # a sweep started in the same second as another gets a folder of its own
                args = [*args, f"hydra.sweep.dir={claim_new('multirun')}"]
            except OSError as e:
                _fail(f"hydra.sweep.dir: cannot create multirun/ here ({e.strerror or e})")
        return args, None, False
    explicit = _value(args, "hydra.run.dir")
    created = explicit is None
    try:
        path = claim_new() if created else Path(explicit).expanduser()
    except OSError as e:
        _fail(f"hydra.run.dir: cannot create outputs/ here ({e.strerror or e})")
    if created:
        args = [*args, f"hydra.run.dir={path}"]
    run = RunDir(path)
    existed = run.path.exists()
    try:
        run.lock()
    except RunDirError as e:
        _fail(str(e))
    if run.stale_lock:
        sys.stderr.write(f"otm: replaced the stale lock of pid {run.stale_lock.get('pid')} (no longer running) "
                         f"in {run.path}\n")
    return args, run, created or not existed


def _admit(name: str, args: list[str], run) -> None:
    """Refuse (exit 2) or finish early (exit 0) before Hydra rewrites the folder's .hydra/ files."""
    cmd = _command(name)
    force = (_value(args, "force") or "false").lower() == "true"
    admission = run.admit(name, split_overrides(args), cmd.EXTENDABLE, resume=_value(args, "resume") is not None,
                          force=force)
    if admission.refusal or admission.done:
        run.unlock()
        if admission.refusal:
            _fail(admission.refusal)
        sys.stderr.write(f"otm: {admission.done}\n")
        sys.exit(0)


class _ConsoleStream:
    """stdout or stderr, as every writer of the run sees it (logging, tqdm, messages): once its reader has
    gone (`otm train | head`, the reading process killed), what is written goes to devnull and the run goes
    on; it still logs to its folder, and records how it ended."""

    def __init__(self, stream):
        self._stream = stream

    def _drop(self) -> None:
        try:  # the buffered text and the interpreter's last flush then go to devnull
            os.dup2(os.open(os.devnull, os.O_WRONLY), self._stream.fileno())
        except (OSError, ValueError):
            pass

    def write(self, text: str) -> int:
        try:
            return self._stream.write(text)
        except BrokenPipeError:
            self._drop()
            return len(text)

    def flush(self) -> None:
        try:
            self._stream.flush()
        except BrokenPipeError:
            self._drop()

    def __getattr__(self, name):
        return getattr(self._stream, name)


def main(argv: list[str] | None = None) -> None:
    """`otm ...`; output piped into a command that stops reading (`otm train --help | head`, or a run's
    log) does not stop it."""
    saved = sys.stdout, sys.stderr
    sys.stdout, sys.stderr = _ConsoleStream(sys.stdout), _ConsoleStream(sys.stderr)
    try:
        _main(argv)
        sys.stdout.flush()
        sys.stderr.flush()
    finally:
        sys.stdout, sys.stderr = saved


def _main(argv: list[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        sys.stdout.write(usage())
        return
    name, args = argv[0], argv[1:]
    if name not in COMMANDS:
        _fail(f"unknown command {name!r}; commands: {', '.join(COMMANDS)}\n\n{usage()}")
    if {"-h", "--help"} & set(args):
        sys.stdout.write(command_help(name))
        return
    if {"-m", "--multirun"} & set(args) and any(a.split("=", 1)[0] in ("-c", "--cfg", "-i", "--info")
                                                for a in args):
        # Hydra takes one of -m and --cfg; `otm train -m hydra/launcher=... --cfg hydra` shows the sweep's config
        args = ["hydra.mode=MULTIRUN", *(a for a in args if a not in ("-m", "--multirun"))]
    args = ["force=true" if a in ("+force", "+force=true") else a for a in args]  # the flag as users write it
    args = _resume_overrides(args)
    args, run, created = _claim_run_dir(name, args)
    if run is not None:
        _admit(name, args, run)
    import hydra

    from otm.commands.task import make_task
    from otm.settings import register

    register()
    cmd = _command(name)
    cmd.register_schemas()
    sys.argv = [f"otm-{name}", *args]
    task = make_task(name, cmd.SETTINGS, cmd.prepare, cmd.execute, cmd.KEY_METRIC, cmd.EXTENDABLE)
    full_error = "HYDRA_FULL_ERROR" in os.environ
    os.environ["HYDRA_FULL_ERROR"] = "1"  # Hydra raises its errors instead of printing them: one line below
    code = 0
    try:
        hydra.main(config_path=str(conf_dir()), config_name=name, version_base="1.3")(task)()
    except SystemExit as e:
        code = e.code
        raise
    except Exception as e:
        code = EXIT_USAGE
        line = composition_error(e)
        if line is None or full_error:
            raise
        _fail(line)
    finally:
        if not full_error:
            os.environ.pop("HYDRA_FULL_ERROR", None)
        if run is not None:
            run.unlock()
            if created and (code == EXIT_USAGE or (isinstance(code, int) and code > 128)):
                run.discard_if_empty()  # a folder made for a run refused at start-up, or stopped before it began


def composition_error(error: BaseException) -> str | None:
    """One line for an error in composing the config (an unknown group option or key, a wrong type,
    an override that does not parse, a YAML file that does not parse); None for any other error."""
    import yaml
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    if isinstance(error, yaml.YAMLError):
        mark = getattr(error, "problem_mark", None)
        where = (f"{mark.name}: line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else "")
        what = " ".join(str(getattr(error, "problem", None) or error).split())
        return f"{where}not valid YAML ({what})"
    if not isinstance(error, (HydraException, OmegaConfBaseException)):
        return None
    parts, seen = [], error
    while seen is not None:
        text = " ".join(str(seen).split("full_key:")[0].split("Config search path:")[0].split())
        if text and text not in parts:
            parts.append(text)
        seen = seen.__cause__
    line = "; ".join(parts) or type(error).__name__
    if "Key 'model' not in" in line:   # a model file that nests its keys under `model:`
        from otm.filtering.state_space import MODEL_LEVEL_HINT

        line += f" ({MODEL_LEVEL_HINT})"
    return line


if __name__ == "__main__":
    main()
