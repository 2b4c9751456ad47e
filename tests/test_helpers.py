"""The shared test helpers check what they claim (a helper that cannot fail would make every test using it vacuous)."""

from __future__ import annotations

from dataclasses import dataclass

import pytest
from helpers import assert_one_line_error


@dataclass
class R:
    code: int
    err: str


def test_one_line_error_accepts_the_contract():
    line = assert_one_line_error(R(3, "warning: x\nerror: a.json: field 'id' is str\n"), 3, "field 'id'")
    assert line.startswith("error: a.json")
    assert_one_line_error(R(2, "error: --k 0 is not positive\n"), 2, r"re:--k \d+")


@pytest.mark.parametrize(
    "res, code, match",
    [
        (R(1, "error: x\n"), 3, None),  # wrong exit code
        (R(3, "error: x\nerror: y\n"), 3, None),  # two error lines
        (R(3, "Traceback (most recent call last):\nerror: x\n"), 3, None),  # a traceback
        (R(3, "error: x\n"), 3, "y"),  # message without the expected part
        (R(3, "progress 10%\nerror: x\n"), 3, None),  # other output on stderr
        (R(3, "warning: nothing\n"), 3, None),  # no error line at all
    ],
)
def test_one_line_error_rejects_everything_else(res, code, match):
    with pytest.raises(AssertionError):
        assert_one_line_error(res, code, match)
