"""One field of many JSON records as a numpy column, strictly typed; the first bad record is named (index, field).

The fast path is C-level: `map(itemgetter)` to pluck, `set(map(type, ...))` to check the JSON types of a whole
column at once (so `true` is never taken for 1: `np.array([1, True])` would be), then one `np.array`/`np.fromiter`
and whole-column range checks. Only when a column fails does a per-record scan run, to name the offending entry.
This is the boundary between untrusted JSON and the array code, which trusts what it is given.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from numbers import Integral, Real
from operator import itemgetter, methodcaller
from typing import Any

import numpy as np

INT64_MAX = np.iinfo(np.int64).max
INT64_MIN = np.iinfo(np.int64).min
_INT = frozenset({int})
_NUMBER = frozenset({int, float})
_BOX_TYPES = frozenset({list, tuple})


class FieldProblem(Exception):
    """A record whose field is missing or malformed: `index` (position in the list) and `field` name it
    (`field` None: the record itself is wrong). str() reads "[index].field: problem"."""

    def __init__(self, index: int, field: str | None, problem: str) -> None:
        super().__init__(f"[{index}]{'' if field is None else '.' + field}: {problem}")
        self.index = index
        self.field = field
        self.problem = problem


def kind(value: Any) -> str:
    """'a string', 'a list', 'an object', 'null', 'a boolean', ...: what a JSON value is, for messages."""
    if value is None:
        return "null"
    if isinstance(value, (bool, np.bool_)):
        return "a boolean"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, dict):
        return "an object"
    if isinstance(value, (list, tuple)):
        return "a list"
    if isinstance(value, Integral):
        return "an integer"
    if isinstance(value, Real):
        return "a number"
    return f"a {type(value).__name__}"


def short(value: Any) -> str:
    """repr(value), cut to 40 characters."""
    text = repr(value.item() if isinstance(value, np.generic) else value)
    return text if len(text) <= 40 else text[:37] + "..."


def number_problem(value: Any, *, integer: bool, json_integer: bool = False) -> str | None:
    """Why `value` is not a finite JSON number (an integer one if `integer`; written as an integer, not `2.0`, if
    `json_integer`), or None if it is. Booleans are never numbers."""
    if value is None:
        return "null is not a number"
    if isinstance(value, (bool, np.bool_)):
        return f"{value!r} is a boolean, not a number"
    if not isinstance(value, Real):
        return f"{short(value)} is {kind(value)}, not a number"
    if isinstance(value, Integral):
        if integer and not (INT64_MIN <= int(value) <= INT64_MAX):
            return f"{value} does not fit in a 64-bit integer"
        return None
    if math.isnan(value):
        return "NaN is not a finite number"
    if math.isinf(value):
        return f"{'-' if value < 0 else ''}inf is not a finite number"
    if integer and (json_integer or not float(value).is_integer()):
        return f"{short(value)} is not an integer"
    return None


def box_problem(value: Any) -> str | None:
    """Why `value` is not a box [x, y, w, h] of four finite numbers with w, h >= 0, or None if it is."""
    if not isinstance(value, (list, tuple, np.ndarray)):
        if value is None:
            return "null is not a list [x, y, w, h]"
        return f"{short(value)} is {kind(value)}, not a list [x, y, w, h]"
    if len(value) != 4:
        return f"{len(value)} values, expected 4 [x, y, w, h]"
    for name, v in zip(("x", "y", "w", "h"), value):
        problem = number_problem(v, integer=False)
        if problem is not None:
            return f"{name} = {problem}"
    if value[2] < 0 or value[3] < 0:
        return f"negative width or height (w={short(value[2])}, h={short(value[3])})"
    return None


def require_objects(records: Sequence[Any]) -> None:
    """Every record is a JSON object; the first that is not raises FieldProblem(i, None, ...)."""
    if set(map(type, records)) <= {dict}:
        return
    for i, r in enumerate(records):
        if not isinstance(r, dict):
            raise FieldProblem(i, None, f"the entry is {kind(r)}, not an object")


def pluck(records: Sequence[dict], field: str, *, required: bool = True, default: Any = None) -> list[Any]:
    """`[r[field] for r in records]` (records are dicts); a record lacking a required field raises FieldProblem."""
    try:
        if required:
            return list(map(itemgetter(field), records))
        return list(map(methodcaller("get", field, default), records))
    except KeyError:
        pass
    except (TypeError, AttributeError):
        require_objects(records)
        raise
    for i, r in enumerate(records):
        if not isinstance(r, dict):
            raise FieldProblem(i, None, f"the entry is {kind(r)}, not an object") from None
        if field not in r:
            raise FieldProblem(i, field, "missing") from None
    raise AssertionError("unreachable: pluck failed without a bad record")  # pragma: no cover


def int_column(values: Sequence[Any] | np.ndarray, field: str, *, json_integer: bool = False) -> np.ndarray:
    """(N,) int64 from JSON integers (integral floats too, unless `json_integer`); booleans, null, strings,
    fractions, non-finite values and integers beyond 64 bits raise FieldProblem naming the first."""
    if isinstance(values, np.ndarray):
        return _int_from_array(values, field)
    types = set(map(type, values))
    if types <= _INT:
        try:
            return np.fromiter(values, dtype=np.int64, count=len(values))
        except OverflowError:
            pass
    elif not json_integer and types <= _NUMBER:
        arr = np.array(values, dtype=np.float64)
        if (np.isfinite(arr) & (arr == np.floor(arr)) & (np.abs(arr) < 2.0**63)).all():
            return np.array([int(v) for v in values], dtype=np.int64)
    _raise_first(values, field, lambda v: number_problem(v, integer=True, json_integer=json_integer))
    raise AssertionError("unreachable")  # pragma: no cover


def float_column(values: Sequence[Any] | np.ndarray, field: str) -> np.ndarray:
    """(N,) float64 of finite JSON numbers; anything else raises FieldProblem naming the first."""
    if isinstance(values, np.ndarray):
        arr = _numeric_array(values, field)
        _check_finite(arr, field, values)
        return arr.astype(np.float64, copy=False).reshape(-1)
    if set(map(type, values)) <= _NUMBER:
        arr = np.array(values, dtype=np.float64).reshape(len(values))
        if np.isfinite(arr).all():
            return arr
    _raise_first(values, field, lambda v: number_problem(v, integer=False))
    raise AssertionError("unreachable")  # pragma: no cover


def box_column(values: Sequence[Any] | np.ndarray, field: str) -> np.ndarray:
    """(N, 4) float64 of [x, y, w, h] boxes; a malformed, non-finite or negative-size box raises FieldProblem."""
    n = len(values)
    boxes: np.ndarray | None = None
    if isinstance(values, np.ndarray):
        if values.ndim == 2 and values.shape[1] == 4 and values.dtype.kind in "iuf":
            boxes = values.astype(np.float64, copy=False)
    elif n == 0:
        return np.zeros((0, 4), dtype=np.float64)
    elif set(map(type, values)) <= _BOX_TYPES and set(map(len, values)) == {4}:
        flat = itertools.chain.from_iterable(values)
        if set(map(type, flat)) <= _NUMBER:
            boxes = np.fromiter(itertools.chain.from_iterable(values), dtype=np.float64, count=4 * n).reshape(n, 4)
    if boxes is not None:
        bad = ~np.isfinite(boxes).all(axis=1) | (boxes[:, 2] < 0) | (boxes[:, 3] < 0)
        if not bad.any():
            return boxes
        i = int(np.flatnonzero(bad)[0])
        raise FieldProblem(i, field, box_problem(values[i]) or "not a box")
    _raise_first(list(values), field, box_problem)
    raise AssertionError("unreachable")  # pragma: no cover


def string_column(values: Sequence[Any], field: str, *, nonempty: bool = True) -> list[str]:
    """The values as given, each a (non-empty, if `nonempty`) string; the first that is not raises FieldProblem."""
    if set(map(type, values)) <= {str} and (not nonempty or all(values)):
        return list(values)

    def problem(v: Any) -> str | None:
        if v is None:
            return "null is not a string"
        if not isinstance(v, str):
            return f"{short(v)} is {kind(v)}, not a string"
        if nonempty and not v.strip():
            return f"{v!r} is empty, expected a name"
        return None

    _raise_first(values, field, problem)
    return list(values)


def first_problem_index(*bad_masks: np.ndarray) -> int:
    """The smallest index that is True in any of the (N,) masks (the caller knows at least one is)."""
    return int(min(np.flatnonzero(m)[0] for m in bad_masks if m.any()))


def _raise_first(values: Sequence[Any], field: str, problem_of: Any) -> None:
    for i, v in enumerate(values):
        problem = problem_of(v)
        if problem is not None:
            raise FieldProblem(i, field, problem)


def _numeric_array(values: np.ndarray, field: str) -> np.ndarray:
    if values.dtype.kind not in "iuf":
        what = "booleans" if values.dtype.kind == "b" else f"dtype {values.dtype}"
        raise FieldProblem(0, field, f"a column of {what}, not numbers")
    return values


def _check_finite(arr: np.ndarray, field: str, values: np.ndarray) -> None:
    if arr.dtype.kind == "f":
        bad = ~np.isfinite(arr)
        if bad.any():
            i = int(np.flatnonzero(bad.reshape(-1))[0])
            raise FieldProblem(i, field, number_problem(float(values.reshape(-1)[i]), integer=False) or "not finite")


def _int_from_array(values: np.ndarray, field: str) -> np.ndarray:
    arr = _numeric_array(values, field).reshape(-1)
    if arr.dtype.kind == "f":
        bad = ~np.isfinite(arr) | (arr != np.floor(arr)) | (np.abs(arr) >= 2.0**63)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise FieldProblem(i, field, number_problem(float(arr[i]), integer=True) or "not an integer")
    elif arr.dtype.kind == "u" and arr.size and int(arr.max()) > INT64_MAX:
        i = int(np.flatnonzero(arr > INT64_MAX)[0])
        raise FieldProblem(i, field, f"{int(arr[i])} does not fit in a 64-bit integer")
    return arr.astype(np.int64)
