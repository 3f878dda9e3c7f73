"""The Hydra task shared by every command: settings, run folder, status and exit codes.

A command module gives ``prepare(settings)`` (build and check everything, before the folder holds
a run) and ``execute(prepared, run, resume)`` (the work, its files and figures; returns the numbers).
Single run: a usage error (a bad setting, an unusable checkpoint, a folder holding another run)
exits 2, a numerical fault 1, a signal 128 + its number (:mod:`otm.stopping`: every long loop
checks the flag, and the run keeps its last checkpoint). Sweep job (-m): an error is recorded in
the job's metrics.json and the task returns None, so the other jobs still run and the sweep
summary lists it; a signal still stops the sweep.
"""

from __future__ import annotations

import logging
import signal
import sys
from collections.abc import Callable
from pathlib import Path

from otm import stopping
from otm.commands.rundir import RunDir, RunDirError

EXIT_USAGE = 2

log = logging.getLogger("otm")


class Refused(Exception):
    """The run folder holds another run: nothing is written there."""


def say(level: int, msg: str, exc_info=None) -> None:
    """Write msg to the run's log file and, once, as one line on stderr (not via the console log)."""
    if isinstance(exc_info, BaseException):
        exc_info = (type(exc_info), exc_info, exc_info.__traceback__)
    record = log.makeRecord(log.name, level, __file__, 0, msg, None, exc_info)
    for handler in logging.getLogger().handlers:
        if isinstance(handler, logging.FileHandler):
            handler.handle(record)
    sys.stderr.write(f"otm: {msg}\n")


def _is_usage(error: Exception) -> bool:
    from otm.errors import CheckpointError
    from otm.settings import ConfigError

    return isinstance(error, (ConfigError, CheckpointError, Refused, RunDirError))


def make_task(command: str, settings_cls: type, prepare: Callable, execute: Callable[..., dict], key_metric: str,
              extendable: tuple[str, ...] = ()):
    """The Hydra task of `otm command`: ``prepare(settings)`` builds and checks, then
    ``execute(prepared, run, resume) -> numbers`` does the work; the task returns
    ``numbers[key_metric]`` (what a sweeper minimises)."""

    def task(cfg) -> float | None:
        from hydra.core.hydra_config import HydraConfig
        from hydra.types import RunMode

        from otm.errors import NumericalFault
        from otm.settings import from_config

        hc = HydraConfig.get()
        run = RunDir(hc.runtime.output_dir)
        multirun = hc.mode == RunMode.MULTIRUN
        overrides = [str(o) for o in hc.overrides.task]
        started = locked = False
        try:
            with stopping.stop_on_signals():
                locked = run.lock()  # False: the CLI took it for this process already
                if run.stale_lock:
                    say(logging.WARNING, f"replaced the stale lock of pid {run.stale_lock.get('pid')} (no longer "
                        f"running) in {run.path}")
                settings = from_config(cfg, settings_cls)
                admission = run.admit(command, overrides, extendable, resume=bool(settings.resume),
                                      force=settings.force)
                if admission.refusal:
                    raise Refused(admission.refusal)
                if admission.done:
                    say(logging.INFO, admission.done)
                    return (run.state() or {}).get(key_metric)
                resume = admission.resume
                prepared = prepare(settings)   # every check, before the folder holds this run
                stopping.check()
                if resume and not settings.resume:
                    say(logging.INFO, f"resuming the interrupted run in {run.path} ({admission.how})")
                elif not resume and admission.how:
                    say(logging.INFO, f"{run.path}: {admission.how}")
                if not resume:  # a resumed run keeps its status (and the overrides there) until it ends
                    run.start(command, overrides)
                    started = True
                numbers = execute(prepared, run, resume)
                run.finish(command, numbers, overrides)
                return numbers.get(key_metric)
        except (stopping.Interrupted, KeyboardInterrupt) as e:
            if isinstance(e, KeyboardInterrupt):  # a second signal while the first was pending
                e = stopping.Interrupted(signal.SIGINT)
            saved = run.checkpoint.exists()
            if saved or started:   # a started run never stays `running` once its process is gone
                run.interrupt(command, str(e), overrides, e.done if e.unit == "iteration" else None, e.signum,
                              unit=e.unit, done=e.done)
            again = ("the same sweep again into its folder" if multirun
                     else f"the same command again with hydra.run.dir={run.path}")
            say(logging.WARNING, f"{e}; checkpoint saved. Resume with: otm {command} resume={run.path} "
                f"(or {again})" if saved else f"{e}; nothing was saved yet ({again} starts it afresh)")
            sys.exit(128 + e.signum)
        except NumericalFault as e:
            kept = (f"the last good checkpoint is kept in {run.path}" if run.checkpoint.exists()
                    else "no checkpoint had been written yet")
            say(logging.ERROR, f"{e}; {kept}; the failure is recorded in {run.metrics_file}")
            run.fail(command, str(e), overrides, e.iteration)
            if not multirun:
                sys.exit(1)
        except Exception as e:
            usage = _is_usage(e)
            if usage:
                say(logging.ERROR, f"error: {e}")
            elif not multirun:
                if started:
                    run.fail(command, f"{type(e).__name__}: {e}", overrides)
                raise
            else:
                say(logging.ERROR, f"error: {type(e).__name__}: {e} (traceback in the job's log)", exc_info=e)
            if started or (multirun and not isinstance(e, (Refused, RunDirError))):
                run.fail(command, str(e) if usage else f"{type(e).__name__}: {e}", overrides,
                         getattr(e, "iteration", None))
            if usage and not multirun:
                sys.exit(EXIT_USAGE)
        finally:
            if locked:
                run.unlock()
        return None

    return task


def conf_dir() -> Path:
    """The shipped configs: otm/conf inside the installed package."""
    return Path(__file__).resolve().parent.parent / "conf"
