"""Checkpoints: written atomically, read without executing code."""

from __future__ import annotations

import os
import pickle
import tempfile
from pathlib import Path

import torch

from otm.errors import CheckpointError


def save_checkpoint(path: Path, state: dict) -> None:
    """Write ``state`` to ``path`` via a temporary file and an atomic rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(state, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    # temporary files of writes that never finished (a process killed mid-write): the write above
    # succeeded, so none of them holds anything the run needs
    for stale in path.parent.glob(f"{path.name}.*.tmp"):
        stale.unlink(missing_ok=True)


def load_checkpoint(path: Path, map_location="cpu") -> dict:
    """Load a checkpoint with ``weights_only=True``: tensors and plain containers only."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no checkpoint file")
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, ValueError, OSError) as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise CheckpointError(f"{path}: not a valid otm checkpoint ({first})") from e


def check_compatible(meta: dict, expected: dict, path: Path) -> None:
    """Refuse a checkpoint made for another manifold, network shape or problem."""
    for k, v in expected.items():
        if meta.get(k) != v:
            raise CheckpointError(f"{path}: made for {k}={meta.get(k)!r}, this run has {k}={v!r}")


def restore_trainer(trainer, path: Path, map_location="cpu") -> None:
    """Continue ``trainer`` from the checkpoint at ``path`` (made for the same ``trainer.meta``)."""
    state = load_checkpoint(path, map_location=map_location)
    check_compatible(state.get("meta", {}), trainer.meta, path)
    if "trainer" not in state:
        raise CheckpointError(f"{path}: holds no trained networks")
    trainer.load_state_dict(state["trainer"])
    trainer.extra = dict(state.get("extra", {}))
