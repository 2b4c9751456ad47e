"""convert.allocator: a converting process reuses the pages of the large arrays it frees."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from pointglip_data.convert.allocator import keep_freed_memory

FAULTS = r"""
import json, resource, sys
import numpy as np
from pointglip_data.convert.allocator import keep_freed_memory
set_ = keep_freed_memory() if sys.argv[1] == "1" else False
a = np.ones(5_000_000)  # 40 MB: above the largest mmap threshold glibc picks by itself (32 MB)
del a
f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(10):
    a = np.ones(5_000_000)
    del a
print(json.dumps({"set": set_, "faults": resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0}))
"""


def _faults(call: bool, env: dict | None = None) -> dict:
    out = subprocess.run(
        [sys.executable, "-c", FAULTS, "1" if call else "0"], capture_output=True, text=True, check=True, env=env
    )
    return json.loads(out.stdout)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt: Linux only")
def test_freed_arrays_keep_their_pages():
    """Ten 40 MB arrays allocated and freed fault their pages in each time by default (10k small pages, or 20
    huge ones where numpy gets them), and not again once the thresholds are raised; a user's own malloc
    settings are left alone."""
    with_setting, default = _faults(True), _faults(False)
    if not with_setting["set"]:
        pytest.skip("this C library has no glibc mallopt")
    assert default["faults"] > 10 * 15  # each array mapped afresh
    assert with_setting["faults"] < 50  # the same heap memory, already mapped
    tuned = _faults(True, {**os.environ, "MALLOC_MMAP_THRESHOLD_": "131072"})
    assert not tuned["set"] and tuned["faults"] > 10 * 15


def test_keep_freed_memory_says_whether_it_set_anything(monkeypatch):
    monkeypatch.setenv("MALLOC_TRIM_THRESHOLD_", "131072")
    assert keep_freed_memory() is False
