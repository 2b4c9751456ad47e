"""The cores this process may run on, for the defaults that depend on them (train threads, convert's write thread)."""

from __future__ import annotations

import os


def machine_cores() -> int:
    """Cores this process may run on (its CPU affinity, which container limits narrow), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - platforms without sched_getaffinity
        return os.cpu_count() or 1
