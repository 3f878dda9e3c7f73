"""Memory guards: estimate what a run will allocate from its settings and refuse, before any training,
what does not fit the machine (one line: the key, the estimate, the memory available)."""

from __future__ import annotations

import logging
import os

from otm.settings import ConfigError

log = logging.getLogger(__name__)

#: share of the available memory one run may plan to use (the rest: torch, Python, the OS)
USABLE_SHARE = 0.8


def available_memory() -> int | None:
    """Bytes of memory available to a new allocation (Linux MemAvailable; else physical pages), or None."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def _gib(n: float) -> str:
    return f"{n / 2**30:.1f} GiB" if n >= 2**28 else f"{n / 2**20:.0f} MiB"


def check_memory(needs: list[tuple[str, object, float]], available: int | None = None) -> None:
    """``needs``: (key, its value, bytes it makes the run allocate at once). Refuse the largest need
    that alone does not fit, else the whole when the sum does not fit; log the estimate otherwise."""
    available = available_memory() if available is None else available
    if available is None or not needs:
        return
    budget = USABLE_SHARE * available
    key, value, need = max(needs, key=lambda n: n[2])
    if need > budget:
        raise ConfigError(f"{key}={value}: needs about {_gib(need)} of memory, {_gib(available)} available "
                          f"(lower it, or run on a larger machine)")
    total = sum(n[2] for n in needs)
    if total > budget:
        parts = ", ".join(f"{k}={v} ~{_gib(b)}" for k, v, b in sorted(needs, key=lambda n: -n[2])[:3])
        raise ConfigError(f"{key}={value}: the run needs about {_gib(total)} of memory together ({parts}), "
                          f"{_gib(available)} available")
    log.debug("memory estimate %s of %s available", _gib(total), _gib(available))
