"""The faults a run can end with that are not bugs, importable without torch (the CLI sorts an error
raised at start-up without loading the training code)."""

from __future__ import annotations


class CheckpointError(RuntimeError):
    """A checkpoint that cannot be used; the message says why."""


class NumericalFault(Exception):
    """The objective or a gradient became NaN/Inf."""

    def __init__(self, iteration: int):
        super().__init__(f"non-finite objective or gradient at iteration {iteration}")
        self.iteration = iteration
