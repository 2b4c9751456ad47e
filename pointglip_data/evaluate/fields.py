"""Turn one field of many JSON records into a numpy column, naming the first bad record (index and field) on failure.

The fast path is one list comprehension and one `np.array` per field; only when that fails (or yields the wrong
kind) does a per-record scan run, to find and name the offending entry. Every check here is the boundary between
untrusted JSON and the array code, which trusts what it is given.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from numbers import Integral, Real
from typing import Any

import numpy as np

_INT64_MAX = np.iinfo(np.int64).max
_INT64_MIN = np.iinfo(np.int64).min


class FieldProblem(Exception):
    """A record whose field is missing or malformed: `index` (position in the list) and `field` name it
    (`field` None: the record itself is wrong). str() reads "[index].field: problem"."""

    def __init__(self, index: int, field: str | None, problem: str) -> None:
        super().__init__(f"[{index}]{'' if field is None else '.' + field}: {problem}")
        self.index = index
        self.field = field
        self.problem = problem


def number_problem(value: Any, *, integer: bool) -> str | None:
    """Why `value` is not a finite JSON number (an integer one if `integer`), or None if it is."""
    if value is None:
        return "null is not a number"
    if isinstance(value, (bool, np.bool_)):
        return f"{value!r} is a boolean, not a number"
    if not isinstance(value, Real):
        return f"{_short(value)} is {kind(value)}, not a number"
    if isinstance(value, Integral):
        if integer and not (_INT64_MIN <= int(value) <= _INT64_MAX):
            return f"{value} does not fit in a 64-bit integer"
        return None
    if math.isnan(value):
        return "NaN is not a finite number"
    if math.isinf(value):
        return f"{'-' if value < 0 else ''}inf is not a finite number"
    if integer and not float(value).is_integer():
        return f"{value!r} is not an integer"
    return None


def box_problem(value: Any) -> str | None:
    """Why `value` is not a box [x, y, w, h] of four finite numbers with w, h >= 0, or None if it is."""
    if not isinstance(value, (list, tuple, np.ndarray)):
        return (
            f"{_short(value)} is {kind(value)}, not a list [x, y, w, h]"
            if value is not None
            else ("null is not a list [x, y, w, h]")
        )
    if len(value) != 4:
        return f"{len(value)} values, expected 4 [x, y, w, h]"
    for name, v in zip(("x", "y", "w", "h"), value):
        problem = number_problem(v, integer=False)
        if problem is not None:
            return f"{name} = {problem}"
    if value[2] < 0 or value[3] < 0:
        return f"negative width or height (w={value[2]!r}, h={value[3]!r})"
    return None


def pluck(records: Sequence[Any], field: str, *, required: bool = True, default: Any = None) -> list[Any]:
    """`[r[field] for r in records]`; a record that is not an object, or lacks a required field, is named."""
    try:
        if required:
            return [r[field] for r in records]
        return [r.get(field, default) for r in records]
    except (KeyError, TypeError, AttributeError):
        pass
    for i, r in enumerate(records):
        if not isinstance(r, dict):
            raise FieldProblem(i, None, f"the entry is {kind(r)}, not an object") from None
        if required and field not in r:
            raise FieldProblem(i, field, "missing") from None
    raise AssertionError("unreachable: pluck failed without a bad record")  # pragma: no cover


def number_column(values: list[Any], field: str, *, integer: bool) -> np.ndarray:
    """A (N,) int64 (if `integer`) or float64 column of finite numbers; the first bad value raises FieldProblem."""
    arr = _try_array(values)
    if arr is not None and arr.ndim == 1 and arr.dtype.kind in "iuf":
        if arr.dtype.kind == "f":
            bad = ~np.isfinite(arr)
            if integer:
                bad |= arr != np.floor(arr)
                bad |= (arr > _INT64_MAX) | (arr < _INT64_MIN)
            if not bad.any():
                return arr.astype(np.int64) if integer else arr.astype(np.float64, copy=False)
        elif arr.dtype.kind == "u" and arr.size and int(arr.max()) > _INT64_MAX:
            pass
        else:
            return arr.astype(np.int64 if integer else np.float64, copy=False)
    for i, v in enumerate(values):
        problem = number_problem(v, integer=integer)
        if problem is not None:
            raise FieldProblem(i, field, problem)
    # Every value is a valid number but numpy could not build one column (e.g. ints beyond int64 mixed in).
    return np.array([int(v) if integer else float(v) for v in values], dtype=np.int64 if integer else np.float64)


def box_column(values: list[Any], field: str) -> np.ndarray:
    """A (N, 4) float64 column of [x, y, w, h] boxes; the first malformed or negative-size box raises FieldProblem."""
    arr = _try_array(values)
    if arr is not None and arr.dtype.kind in "iuf" and (arr.shape == (len(values), 4) or len(values) == 0):
        boxes = arr.astype(np.float64, copy=False).reshape(len(values), 4)
        finite = np.isfinite(boxes).all(axis=1)
        if finite.all() and not (boxes[:, 2:] < 0).any():
            return boxes
    for i, v in enumerate(values):
        problem = box_problem(v)
        if problem is not None:
            raise FieldProblem(i, field, problem)
    return np.array([[float(c) for c in v] for v in values], dtype=np.float64).reshape(len(values), 4)


def first_problem_index(*bad_masks: np.ndarray) -> int:
    """The smallest index that is True in any of the (N,) masks (the caller knows at least one is)."""
    return int(min(np.flatnonzero(m)[0] for m in bad_masks if m.any()))


def _try_array(values: list[Any]) -> np.ndarray | None:
    try:
        return np.asarray(values)
    except (ValueError, TypeError, OverflowError):
        return None


def kind(value: Any) -> str:
    """'a string', 'a list', 'an object', 'null', ...: what a JSON value is, for messages."""
    if value is None:
        return "null"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, dict):
        return "an object"
    if isinstance(value, (list, tuple)):
        return "a list"
    return f"a {type(value).__name__}"


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."
