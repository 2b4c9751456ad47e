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
