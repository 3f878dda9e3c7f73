"""Per-manifold tables of other subsystems (fast metrics, exact solvers, plots), looked up by class.

A manifold knows only its geometry; a subsystem that has a special case for some manifold keeps a
table ``{manifold class: entry}`` and reads it with :func:`for_manifold`, so subclasses inherit
their parent's entry and a manifold with no entry gets the subsystem's generic path.
"""

from __future__ import annotations

from collections.abc import Callable, MutableMapping
from typing import TypeVar

T = TypeVar("T")


def for_manifold(table: MutableMapping[type, T], manifold) -> T | None:
    """The entry of the manifold's class in ``table`` (nearest in its MRO), or None."""
    for klass in type(manifold).__mro__:
        if klass in table:
            return table[klass]
    return None


def registrar(table: MutableMapping[type, T]) -> Callable[[type], Callable[[T], T]]:
    """A decorator factory: ``@register(cls)`` puts the decorated function into ``table`` for ``cls``."""
    def register(cls: type) -> Callable[[T], T]:
        def deco(fn: T) -> T:
            table[cls] = fn
            return fn
        return deco
    return register
