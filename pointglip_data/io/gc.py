"""Pausing Python's cyclic garbage collector around bulk parsing."""

from __future__ import annotations

import contextlib
import gc
from collections.abc import Iterator


@contextlib.contextmanager
def gc_paused() -> Iterator[None]:
    """Pause the cyclic garbage collector while JSON is parsed into millions of dicts and lists.

    None of those containers form cycles (reference counting frees them), but allocating them triggers a
    collector pass every few hundred thousand objects, which makes parsing a nuScenes- or COCO-sized file several
    times slower (measured by tools/bench_tables.py and tools/bench_fewshot.py).
    """
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()
