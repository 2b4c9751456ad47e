"""Helpers shared by the tests of every stage (import as `from helpers import ...`; tests/ is on sys.path)."""

from __future__ import annotations

import re
from typing import Protocol


class _Result(Protocol):
    code: int
    err: str


def assert_one_line_error(res: _Result, code: int, match: str | None = None, *, warnings_allowed: bool = True) -> str:
    """The README's contract for a user error: exit `code`, exactly one `error: ...` line on stderr (containing
    `match`, a plain substring, or a regex when it starts with `re:`), and no traceback. Returns that line.

    `warnings_allowed`: `warning: ...` lines may come before the error (progress bars and tables may not).
    """
    assert res.code == code, f"exit {res.code}, wanted {code}; stderr:\n{res.err}"
    assert "Traceback" not in res.err, res.err
    lines = [ln for ln in res.err.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("error:")]
    assert len(errors) == 1, f"wanted one 'error:' line, got {len(errors)}:\n{res.err}"
    others = [ln for ln in lines if not ln.startswith("error:")]
    if warnings_allowed:
        others = [ln for ln in others if not ln.startswith("warning:")]
    assert not others, f"stderr holds more than the error line:\n{res.err}"
    line = errors[0]
    if match is not None:
        if match.startswith("re:"):
            assert re.search(match[3:], line), (match, line)
        else:
            assert match in line, (match, line)
    return line


# `python -c CONVERT_PAUSED HOLD convert ...`: the CLI, with every keyframe writer (the write thread, a worker
# process, or the run itself) holding still after its record is written, until the folder HOLD holds a file `go`
# (a writer that holds creates HOLD/paused). A test then interrupts or kills a run that is certainly midway,
# instead of racing it against the clock.
CONVERT_PAUSED = """
import pathlib, runpy, sys, time
from pointglip_data.convert import pipeline

hold = pathlib.Path(sys.argv.pop(1))
real = pipeline.write_job

def write_job(result, job):
    record = real(result, job)
    if not (hold / "go").exists():
        (hold / "paused").touch()
        while not (hold / "go").exists():
            time.sleep(0.005)
    return record

pipeline.write_job = write_job
runpy.run_module("pointglip_data", run_name="__main__", alter_sys=True)
"""


def wait_for(path, proc, timeout: float = 300.0) -> None:
    """Wait until `path` exists (the paused run has written a record); fail if `proc` ends or time runs out."""
    import time
    from pathlib import Path

    deadline = time.monotonic() + timeout
    while not Path(path).exists():
        assert proc.poll() is None, f"the run ended (exit {proc.returncode}) before it paused"
        assert time.monotonic() < deadline, "the run did not pause"
        time.sleep(0.005)
