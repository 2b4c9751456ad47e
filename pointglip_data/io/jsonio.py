"""JSON reading and writing with stable bytes (sorted keys are *not* forced: field order is part of the format)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import orjson

from pointglip_data.errors import PointglipError
from pointglip_data.io.atomic import atomic_write_bytes

_OPTS = orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_NON_STR_KEYS


def _default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, (set, frozenset)):
        return sorted(obj)
    raise TypeError(f"cannot serialise {type(obj).__name__} to JSON")


def dumps_json(obj: Any, *, indent: bool = True) -> bytes:
    """Serialise `obj` to JSON bytes; identical inputs give identical bytes on every machine."""
    opts = _OPTS | (orjson.OPT_INDENT_2 if indent else 0)
    return orjson.dumps(obj, default=_default, option=opts) + (b"\n" if indent else b"")


def write_json(path: str | os.PathLike[str], obj: Any, *, indent: bool = True) -> None:
    """Write `obj` as JSON to `path` atomically."""
    atomic_write_bytes(path, dumps_json(obj, indent=indent))


def read_bytes(
    path: str | os.PathLike[str], *, error: type[PointglipError] = PointglipError, what: str = "file"
) -> bytes:
    """Read a whole file; a missing, folder or unreadable path raises `error` with a one-line message naming it."""
    p = Path(path)
    try:
        return p.read_bytes()
    except FileNotFoundError:
        raise error(f"{p}: {what} not found") from None
    except IsADirectoryError:
        raise error(f"{p}: expected a {what}, found a folder") from None
    except OSError as exc:
        raise error(f"{p}: cannot read {what} ({exc.strerror or exc})") from None


def parse_json(raw: bytes, where: str | os.PathLike[str], *, error: type[PointglipError] = PointglipError) -> Any:
    """Parse JSON bytes read from `where`; malformed JSON raises `error` naming it."""
    try:
        return orjson.loads(raw)
    except orjson.JSONDecodeError as exc:
        raise error(f"{where}: malformed JSON ({exc})") from None


def read_json(
    path: str | os.PathLike[str], *, error: type[PointglipError] = PointglipError, what: str = "JSON file"
) -> Any:
    """Read a JSON file; a missing or malformed file raises `error` with a one-line message naming the file."""
    return parse_json(read_bytes(path, error=error, what=what), Path(path), error=error)
