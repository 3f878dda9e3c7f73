"""A run folder: its file names, its status, its metrics and whether a new run may use it.

Every run of `otm train` / `otm filter` owns one folder (Hydra picks it). ``metrics.json`` always
holds the run's ``status``:

- ``running``: written when the run starts, with its command and overrides;
- ``finished``: the run's numbers (the status is added to them);
- ``failed``: the error, and the iteration for a numerical fault;
- ``interrupted``: a signal stopped it after writing the checkpoint.

A folder that holds a run is never reused by another: a run with the same command and overrides
continues an interrupted (or killed) one from its checkpoint; anything else is refused.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

CHECKPOINT = "checkpoint.pt"
METRICS = "metrics.json"
HISTORY = "history.json"
OVERRIDES = ".hydra/overrides.yaml"
STATUSES = ("running", "finished", "failed", "interrupted")


def _finite(value: Any) -> Any:
    """JSON-safe numbers: NaN and infinities become null (json.dumps would write invalid JSON)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value


def write_json(path: Path, value: Any) -> None:
    """Write ``value`` as JSON through a temporary file and an atomic rename."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(_finite(value), indent=2) + "\n")
    tmp.replace(path)


def override_map(lines) -> dict[str, str] | None:
    """Task overrides as key -> value (Hydra's parser; hydra.* and resume= left out); None if unparsable."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    try:
        parsed = OverridesParser.create().parse_overrides([str(x) for x in lines])
    except Exception:  # a syntax error: Hydra reports it when it composes the config
        return None
    return {o.get_key_element(): o.get_value_element_as_str() for o in parsed
            if not o.is_hydra_override() and o.key_or_group != "resume"}


def difference(before: dict[str, str], now: dict[str, str]) -> str:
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


@dataclass
class Admission:
    """What a new run may do in a folder: start afresh, continue the run there, or nothing (refusal)."""

    resume: bool = False
    refusal: str | None = None
    how: str = ""


class RunDir:
    """One run folder."""

    def __init__(self, path: str | Path):
        self.path = Path(path)

    def __repr__(self) -> str:
        return f"RunDir({str(self.path)!r})"

    @property
    def checkpoint(self) -> Path:
        return self.path / CHECKPOINT

    @property
    def metrics_file(self) -> Path:
        return self.path / METRICS

    def file(self, name: str) -> Path:
        return self.path / name

    # ---- status -------------------------------------------------------------------------

    def state(self) -> dict | None:
        """metrics.json as a mapping; None when absent or unreadable."""
        try:
            value = json.loads(self.metrics_file.read_text())
        except (OSError, ValueError):
            return None
        return value if isinstance(value, dict) else None

    def status(self) -> str | None:
        """running | finished | failed | interrupted, or None where no run was started here."""
        state = self.state()
        if state is None:
            if self.metrics_file.exists():
                return "failed"
            # a checkpoint and no status: killed before it could write one (SIGKILL, a node failure)
            return "running" if self.checkpoint.exists() else None
        status = state.get("status", "finished")  # metrics.json without a status: finished (older runs)
        return status if status in STATUSES else "finished"

    def holds_run(self) -> bool:
        return self.checkpoint.exists() or self.metrics_file.exists()

    def saved_overrides(self) -> list[str] | None:
        """The overrides that started the run here: its status file's, else Hydra's .hydra/overrides.yaml."""
        state = self.state() or {}
        if isinstance(state.get("overrides"), list):
            return [str(o) for o in state["overrides"]]
        saved = self.path / OVERRIDES
        if not saved.is_file():
            return None
        from omegaconf import OmegaConf

        return [str(o) for o in OmegaConf.load(saved)]

    def admit(self, command: str, overrides: list[str] | None) -> Admission:
        """May `otm command overrides` run here? Continue an unfinished run with the same command and
        overrides (from its checkpoint); refuse a finished or failed run, or other overrides."""
        if not self.holds_run():
            return Admission()
        status, state = self.status(), self.state() or {}
        taken = (f"{self.path} already holds a run ({status}); continue it with `otm {state.get('command', command)} "
                 f"resume={self.path}` or choose another hydra.run.dir")
        if status not in ("running", "interrupted") or not self.checkpoint.is_file():
            return Admission(refusal=taken)
        if state.get("command", command) != command:
            return Admission(refusal=f"{self.path} holds an `otm {state['command']}` run, not `otm {command}`")
        saved = self.saved_overrides()
        before = None if saved is None else override_map(saved)
        now = None if overrides is None else override_map(overrides)
        if before is None or now is None:
            return Admission(refusal=taken)
        diff = difference(before, now)
        if diff:
            return Admission(refusal=f"{self.path} holds an {status} run with other overrides ({diff}); rerun "
                                     f"its own command to resume it, continue it with `otm {command} "
                                     f"resume={self.path}`, or choose another hydra.run.dir")
        how = f"{CHECKPOINT}, same overrides" if status == "interrupted" else f"{CHECKPOINT} of a killed run, same overrides"
        return Admission(resume=True, how=how)

    # ---- writing ------------------------------------------------------------------------

    def start(self, command: str, overrides: list[str]) -> None:
        """Mark the folder as holding a running `otm command` run."""
        self.path.mkdir(parents=True, exist_ok=True)
        write_json(self.metrics_file, {"status": "running", "command": command, "overrides": list(overrides)})

    def finish(self, numbers: dict) -> None:
        """The run's numbers, status finished."""
        write_json(self.metrics_file, {**numbers, "status": "finished"})

    def fail(self, command: str, message: str, overrides: list[str], iteration: int | None = None) -> None:
        write_json(self.metrics_file, {"status": "failed", "command": command, "error": message,
                                       "iteration": iteration, "overrides": list(overrides)})

    def interrupt(self, command: str, message: str, overrides: list[str], iteration: int | None,
                  signum: int) -> None:
        write_json(self.metrics_file, {"status": "interrupted", "command": command, "error": message,
                                       "iteration": iteration, "signal": signum, "overrides": list(overrides)})

    def write_json(self, name: str, value: Any) -> Path:
        path = self.path / name
        write_json(path, value)
        return path
