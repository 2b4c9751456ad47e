"""The 13 nuScenes tables, loaded into compact column arrays and indexed by token.

The devkit keeps every table as a list of Python dicts. At v1.0-trainval scale (2.6M sample_data rows, 1.17M
annotations) that costs several GB, so this loader streams each JSON file in blocks, parses whole records with
orjson, and keeps each field as one numpy column: tokens as fixed-width bytes, vectors as (N, 3) / (N, 4) float64.
Lookups by token are binary searches over a sorted copy of the token column.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from operator import itemgetter
from pathlib import Path
from typing import Any, NoReturn

import numpy as np
import orjson

from pointglip_data.errors import DatasetFormatError


@dataclass(frozen=True)
class Field:
    """One field of a table: its name, how it is stored, and the table a token field points to."""

    name: str
    kind: str  # token | ref | str | text | int | float | bool | vec3 | vec4 | refs | intrinsic
    ref: str | None = None
    optional: bool = False
    allow_empty: bool = False  # a ref that may be "" (prev/next at the ends of a chain, unknown visibility)
    dangling_ok: bool = False  # map.log_tokens: the official mini split lists logs it does not ship


def _f(name: str, kind: str, ref: str | None = None, **kw: Any) -> Field:
    return Field(name, kind, ref, **kw)


TABLES: dict[str, tuple[Field, ...]] = {
    "category": (_f("token", "token"), _f("name", "str"), _f("description", "text"), _f("index", "int", optional=True)),
    "attribute": (_f("token", "token"), _f("name", "str"), _f("description", "text")),
    "visibility": (_f("token", "token"), _f("level", "str"), _f("description", "text")),
    "instance": (
        _f("token", "token"),
        _f("category_token", "ref", "category"),
        _f("nbr_annotations", "int"),
        _f("first_annotation_token", "ref", "sample_annotation"),
        _f("last_annotation_token", "ref", "sample_annotation"),
    ),
    "sensor": (_f("token", "token"), _f("channel", "str"), _f("modality", "str")),
    "calibrated_sensor": (
        _f("token", "token"),
        _f("sensor_token", "ref", "sensor"),
        _f("translation", "vec3"),
        _f("rotation", "vec4"),
        _f("camera_intrinsic", "intrinsic"),
    ),
    "ego_pose": (_f("token", "token"), _f("timestamp", "int"), _f("rotation", "vec4"), _f("translation", "vec3")),
    "log": (
        _f("token", "token"),
        _f("logfile", "str"),
        _f("vehicle", "str"),
        _f("date_captured", "str"),
        _f("location", "str"),
    ),
    "scene": (
        _f("token", "token"),
        _f("log_token", "ref", "log"),
        _f("nbr_samples", "int"),
        _f("first_sample_token", "ref", "sample"),
        _f("last_sample_token", "ref", "sample"),
        _f("name", "str"),
        _f("description", "text"),
    ),
    "sample": (
        _f("token", "token"),
        _f("timestamp", "int"),
        _f("prev", "ref", "sample", allow_empty=True),
        _f("next", "ref", "sample", allow_empty=True),
        _f("scene_token", "ref", "scene"),
    ),
    "sample_data": (
        _f("token", "token"),
        _f("sample_token", "ref", "sample"),
        _f("ego_pose_token", "ref", "ego_pose"),
        _f("calibrated_sensor_token", "ref", "calibrated_sensor"),
        _f("timestamp", "int"),
        _f("fileformat", "str"),
        _f("is_key_frame", "bool"),
        _f("height", "int"),
        _f("width", "int"),
        _f("filename", "str"),
        _f("prev", "ref", "sample_data", allow_empty=True),
        _f("next", "ref", "sample_data", allow_empty=True),
    ),
    "sample_annotation": (
        _f("token", "token"),
        _f("sample_token", "ref", "sample"),
        _f("instance_token", "ref", "instance"),
        _f("visibility_token", "ref", "visibility", allow_empty=True),
        _f("attribute_tokens", "refs", "attribute"),
        _f("translation", "vec3"),
        _f("size", "vec3"),
        _f("rotation", "vec4"),
        _f("prev", "ref", "sample_annotation", allow_empty=True),
        _f("next", "ref", "sample_annotation", allow_empty=True),
        _f("num_lidar_pts", "int"),
        _f("num_radar_pts", "int"),
    ),
    "map": (
        _f("token", "token"),
        _f("log_tokens", "refs", "log", dangling_ok=True),
        _f("category", "str"),
        _f("filename", "str"),
    ),
}

TABLE_NAMES: tuple[str, ...] = tuple(TABLES)

BLOCK_BYTES = 16 << 20  # parsed records of one block cost ~10x its size in Python objects; keep it modest


@dataclass(frozen=True, eq=False)
class TokenLists:
    """A column of token lists (attribute_tokens, log_tokens) stored flat: row i is values[offsets[i]:offsets[i+1]]."""

    values: np.ndarray  # (K,) bytes tokens
    offsets: np.ndarray  # (N + 1,) int64

    def __len__(self) -> int:
        return len(self.offsets) - 1

    def __getitem__(self, row: int) -> list[str]:
        return [v.decode() for v in self.values[self.offsets[row] : self.offsets[row + 1]]]

    @property
    def owners(self) -> np.ndarray:
        """(K,) row of each flat value."""
        return np.repeat(np.arange(len(self)), np.diff(self.offsets))

    @staticmethod
    def concat(parts: list[TokenLists]) -> TokenLists:
        values = np.concatenate([p.values for p in parts]) if parts else np.zeros(0, "S32")
        sizes = np.concatenate([np.diff(p.offsets) for p in parts]) if parts else np.zeros(0, np.int64)
        return TokenLists(values, np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64))


_WHITESPACE = b" \t\r\n"


class Table:
    """One nuScenes table as columns: `table["translation"]` is an (N, 3) float64 array, token fields are bytes."""

    def __init__(self, name: str, path: Path, columns: dict[str, Any], n: int) -> None:
        self.name = name
        self.path = path
        self.columns = columns
        self.n = n

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, field: str) -> Any:
        return self.columns[field]

    def __contains__(self, field: str) -> bool:
        return field in self.columns

    @functools.cached_property
    def _index(self) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """(order, sorted tokens, sorted uint64 keys or None): the token column sorted for binary search."""
        tokens = self.columns["token"]
        keys = token_keys(tokens)
        if keys is not None:
            order = np.argsort(keys, kind="stable")
            sorted_keys = keys[order]
        else:
            order = np.argsort(tokens, kind="stable")
            sorted_keys = None
        sorted_tokens = tokens[order]
        if len(sorted_tokens) > 1:
            same = (
                (sorted_keys[1:] == sorted_keys[:-1])
                if sorted_keys is not None
                else (sorted_tokens[1:] == sorted_tokens[:-1])
            )
            dup = np.flatnonzero(same)
            if len(dup):
                if sorted_keys is not None and not (sorted_tokens[dup] == sorted_tokens[dup + 1]).all():
                    # two tokens share their first 64 bits: search the bytes instead
                    order = np.argsort(tokens, kind="stable")
                    sorted_tokens, sorted_keys = tokens[order], None
                    dup = np.flatnonzero(sorted_tokens[1:] == sorted_tokens[:-1])
                if len(dup):
                    token = sorted_tokens[dup[0]].decode()
                    raise DatasetFormatError(f"{self.path}: table {self.name} has token {token} more than once")
        return order, sorted_tokens, sorted_keys

    def rows(self, tokens: np.ndarray) -> np.ndarray:
        """Row numbers (int64) of `tokens` (bytes array); -1 where a token is not in the table.

        Queries are sorted first (a radix sort of their 64-bit keys): binary searches for ascending keys walk the
        table in order, where random ones miss the cache at every step (several times faster at trainval scale).
        """
        tokens = np.asarray(tokens)
        if tokens.dtype.kind == "U":
            tokens = np.char.encode(tokens, "ascii")
        order, sorted_tokens, sorted_keys = self._index
        if len(sorted_tokens) == 0 or tokens.size == 0:
            return np.full(tokens.shape, -1, dtype=np.int64)
        if sorted_keys is not None and tokens.dtype != sorted_tokens.dtype:
            tokens = tokens.astype(sorted_tokens.dtype)  # b"" and short tokens: same width, so keys line up
        q = token_keys(tokens) if sorted_keys is not None else None
        flat = tokens.reshape(-1)
        if q is not None:
            assert sorted_keys is not None  # keys are built for both sides or for neither
            q_order = np.argsort(q.reshape(-1), kind="stable")
            pos = np.searchsorted(sorted_keys, q.reshape(-1)[q_order])
        else:
            q_order = np.argsort(flat, kind="stable")
            pos = np.searchsorted(sorted_tokens, flat[q_order])
        pos_c = np.minimum(pos, len(sorted_tokens) - 1)
        found = sorted_tokens[pos_c] == flat[q_order]
        out = np.empty(flat.shape, dtype=np.int64)
        out[q_order] = np.where(found, order[pos_c], -1)
        return out.reshape(tokens.shape)

    def row(self, token: str) -> int:
        """Row number of one token; DatasetFormatError naming the table if absent."""
        r = int(self.rows(np.array([token.encode("ascii", "replace")]))[0])
        if r < 0:
            raise DatasetFormatError(f"{self.path}: no {self.name} with token {token}")
        return r

    def text(self, field: str, row: int) -> str:
        """Field `field` of row `row` as str (bytes columns are decoded)."""
        v = self.columns[field][row]
        return v.decode("utf-8") if isinstance(v, bytes) else str(v)


_NIBBLE = (np.arange(256) & 0x0F).astype(np.uint8)  # '0'-'9' -> 0-9; other bytes: some value, deterministically
_NIBBLE[np.frombuffer(b"abcdefABCDEF", np.uint8)] = np.tile(np.arange(10, 16, dtype=np.uint8), 2)


def token_keys(tokens: np.ndarray) -> np.ndarray | None:
    """uint64 sort keys of tokens: the first 16 characters read as hex digits (64 bits of a nuScenes token).

    Sorting 64-bit integers is far faster than sorting 32-byte strings. Distinct tokens may share a key (tokens
    that are not hex, or a 1-in-2^64 coincidence), so callers confirm every match on the full token and fall back
    to byte-string search when a table has two tokens with one key. None for tokens under 16 bytes wide.
    """
    if tokens.dtype.kind != "S" or tokens.dtype.itemsize < 16:
        return None
    b = np.ascontiguousarray(tokens).view(np.uint8).reshape(-1, tokens.dtype.itemsize)[:, :16]
    n = _NIBBLE[b]
    packed = np.ascontiguousarray((n[:, 0::2] << 4) | n[:, 1::2])
    return packed.view(">u8").reshape(tokens.shape).astype(np.uint64)


def load_table(table_root: Path, name: str) -> Table:
    """Load `table_root/<name>.json` into a Table, with one-line DatasetFormatErrors for anything malformed."""
    path = table_root / f"{name}.json"
    if not path.is_file():
        raise DatasetFormatError(f"{path}: table {name} is missing")
    fields = TABLES[name]
    parts: dict[str, list[Any]] = {f.name: [] for f in fields}
    n = 0
    for records in iter_record_chunks(path):
        if records and set(map(type, records)) != {dict}:
            bad = next(i for i, r in enumerate(records) if type(r) is not dict)
            raise DatasetFormatError(f"{path}: record {n + bad} of table {name} is not a JSON object")
        for f in fields:
            parts[f.name].append(_column(path, name, f, records, n))
        n += len(records)
    columns: dict[str, Any] = {}
    for f in fields:
        chunks = [c for c in parts[f.name] if c is not None]
        if f.optional and len(chunks) < len(parts[f.name]):
            continue  # an optional field missing from some records is dropped altogether
        columns[f.name] = _concat(f, chunks)
    return Table(name, path, columns, n)


def _empty(f: Field) -> Any:
    return {
        "token": np.zeros(0, "S32"), "ref": np.zeros(0, "S32"), "str": np.zeros(0, "S1"), "text": [],
        "int": np.zeros(0, np.int64), "float": np.zeros(0), "bool": np.zeros(0, bool), "vec3": np.zeros((0, 3)),
        "vec4": np.zeros((0, 4)), "refs": TokenLists(np.zeros(0, "S32"), np.zeros(1, np.int64)),
        "intrinsic": np.zeros((0, 3, 3)),
    }[f.kind]  # fmt: skip


def _concat(f: Field, chunks: list[Any]) -> Any:
    if not chunks:
        return _empty(f)
    if f.kind == "text":
        return [v for c in chunks for v in c]
    if f.kind == "refs":
        return TokenLists.concat(chunks)
    return np.concatenate(chunks) if len(chunks) > 1 else chunks[0]


def _column(path: Path, table: str, f: Field, records: list[dict], offset: int) -> Any:
    """Turn one field of a chunk of records into a column; None when an optional field is absent."""
    try:
        values = list(map(itemgetter(f.name), records))
    except KeyError:
        if f.optional:
            return None
        i = next(i for i, r in enumerate(records) if f.name not in r)
        raise DatasetFormatError(f"{path}: {_where(table, records, i, offset)} has no field '{f.name}'") from None
    return _COLUMN_OF_KIND[f.kind](_Site(path, table, f, records, offset), values)


@dataclass(frozen=True)
class _Site:
    """Where a column comes from, to name the record and field of a bad value."""

    path: Path
    table: str
    field: Field
    records: list[dict]
    offset: int

    def fail(self, i: int, problem: str) -> NoReturn:
        where = _where(self.table, self.records, i, self.offset)
        raise DatasetFormatError(f"{self.path}: {where} field '{self.field.name}' {problem}")

    def check_types(self, values: list, allowed: tuple[type, ...], what: str) -> None:
        if set(map(type, values)) - set(allowed):
            i = next(i for i, v in enumerate(values) if type(v) not in allowed)
            self.fail(i, f"should be {what}, got {values[i]!r}")


def _strings(site: _Site, values: list) -> np.ndarray:
    site.check_types(values, (str,), "a string")
    kind = site.field.kind
    try:
        # a fixed width per column (32 for tokens; else the chunk's longest, rounded up to 16) makes the
        # chunks' arrays the same dtype, so joining them is a copy, not a conversion
        longest = max(map(len, values), default=1)
        width = 32 if kind != "str" and longest <= 32 else -(-max(longest, 1) // 16) * 16
        return np.array(values, dtype=f"S{width}") if values else np.zeros(0, "S32")
    except UnicodeEncodeError:
        if kind == "str":
            return np.array(values, dtype=object)
        site.fail(next(i for i, v in enumerate(values) if not v.isascii()), "is not an ASCII token")


def _text(site: _Site, values: list) -> list:
    site.check_types(values, (str,), "a string")
    return values


def _ints(site: _Site, values: list) -> np.ndarray:
    site.check_types(values, (int,), "an integer")
    return np.fromiter(values, dtype=np.int64, count=len(values))


def _floats(site: _Site, values: list) -> np.ndarray:
    site.check_types(values, (int, float), "a number")
    return np.array(values, dtype=np.float64)


def _bools(site: _Site, values: list) -> np.ndarray:
    site.check_types(values, (bool,), "true or false")
    return np.array(values, dtype=bool)


def _vectors(site: _Site, values: list) -> np.ndarray:
    width = 3 if site.field.kind == "vec3" else 4
    arr = _fixed_vectors(values, width)
    if arr is None:
        i = next((i for i, v in enumerate(values) if not _is_numbers(v, width)), 0)
        site.fail(i, f"should be {width} numbers, got {values[i]!r}")
    return arr


def _token_lists(site: _Site, values: list) -> TokenLists:
    site.check_types(values, (list,), "a list of tokens")
    flat = [t for v in values for t in v]
    if set(map(type, flat)) - {str}:
        i = next(i for i, v in enumerate(values) if any(type(t) is not str for t in v))
        site.fail(i, f"should be a list of tokens, got {values[i]!r}")
    sizes = np.fromiter(map(len, values), dtype=np.int64, count=len(values))
    return TokenLists(
        np.array(flat, dtype="S") if flat else np.zeros(0, "S32"),
        np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64),
    )


def _intrinsics(site: _Site, values: list) -> np.ndarray:
    out = np.full((len(values), 3, 3), np.nan)
    for i, v in enumerate(values):
        if v == []:
            continue
        if not (type(v) is list and len(v) == 3 and all(_is_numbers(row, 3) for row in v)):
            site.fail(i, f"should be [] or a 3x3 matrix, got {v!r}")
        out[i] = v
    return out


# One converter per field kind (see `Field.kind`); each checks the chunk's values and names the first bad one.
_COLUMN_OF_KIND: dict[str, Callable[[_Site, list], Any]] = {
    "token": _strings,
    "ref": _strings,
    "str": _strings,
    "text": _text,
    "int": _ints,
    "float": _floats,
    "bool": _bools,
    "vec3": _vectors,
    "vec4": _vectors,
    "refs": _token_lists,
    "intrinsic": _intrinsics,
}


def _fixed_vectors(values: list, width: int) -> np.ndarray | None:
    """(N, width) float64 from a list of number lists, or None if any item is not `width` numbers.

    pyarrow converts nested Python lists about three times faster than numpy does.
    """
    import pyarrow as pa

    if not values:
        return np.zeros((0, width))
    try:
        arr = pa.array(values, type=pa.list_(pa.float64(), width))
    except (pa.ArrowInvalid, pa.ArrowTypeError, TypeError, ValueError, OverflowError):
        return None
    if arr.null_count:
        return None
    flat = arr.flatten()
    if flat.null_count:
        return None
    return flat.to_numpy(zero_copy_only=False).reshape(len(values), width).copy()  # writable: repairs happen in place


def _is_numbers(v: Any, width: int) -> bool:
    return type(v) is list and len(v) == width and all(type(x) in (int, float) for x in v)


def _where(table: str, records: list[dict], i: int, offset: int) -> str:
    token = records[i].get("token") if isinstance(records[i], dict) else None
    return f"{table} record {offset + i}" + (f" (token {token})" if isinstance(token, str) else "")


def iter_record_chunks(path: Path, block_bytes: int = BLOCK_BYTES) -> Iterator[list[dict]]:
    """Yield the records of a JSON array file in chunks, never holding more than about one block of text.

    Each block is cut after its last `}` that is followed by `,` (or by the closing `]`) and parsed with orjson.
    A cut inside a string leaves that string open, so the parse fails; then the block's record boundaries are
    found exactly (`_record_bounds`). Brackets are written into the buffer in place to avoid copying blocks.
    """
    with open(path, "rb") as fh:
        head = fh.read(block_bytes)
        stripped = head.lstrip(_WHITESPACE)
        if not stripped:
            raise DatasetFormatError(f"{path}: empty file (expected a JSON array of records)")
        if stripped[:1] != b"[":
            raise DatasetFormatError(f"{path}: not a JSON array of records (starts with {stripped[:20]!r})")
        consumed = len(head) - len(stripped)  # file offset of buf[0]; buf keeps the '[' so a record never starts at 0
        buf = bytearray(stripped)
        eof = len(head) < block_bytes
        first = True
        while True:
            lo = buf.find(b"{")
            if lo > 0:
                between = bytes(buf[1 if first else 0 : lo]).strip(_WHITESPACE)
                if between not in (b"", b","):
                    raise DatasetFormatError(
                        f"{path}: malformed JSON at line {_line_of(path, consumed)} (unexpected {between[:20]!r})"
                    )
                cut = _fast_cut(buf, lo, eof)
                records = _parse_chunk(buf, lo, cut) if cut > lo else None
                if records is None:
                    starts, ends = _record_bounds(bytes(buf))
                    cut = int(ends[-1]) + 1 if len(ends) else -1
                    if cut > lo:
                        records = _parse_chunk(buf, lo, cut, path=path, offset=consumed)
                if records is not None:
                    yield records
                    first = False
                    consumed += cut
                    del buf[:cut]
                    continue
            if eof:
                break
            more = fh.read(block_bytes)
            eof = len(more) < block_bytes
            buf += more
        tail = bytes(buf).strip(_WHITESPACE)
        if first and tail.startswith(b"["):
            tail = tail[1:].lstrip(_WHITESPACE)
        elif tail.startswith(b","):
            tail = tail[1:].lstrip(_WHITESPACE)
        if tail != b"]":
            raise DatasetFormatError(
                f"{path}: malformed or truncated JSON at line {_line_of(path, consumed)} (expected ']' to close the array)"
            )


def _fast_cut(buf: bytearray, lo: int, eof: bool, tries: int = 64) -> int:
    """Offset just past the last `}` followed by optional whitespace and `,` (or `]` at the end of the file)."""
    i = len(buf)
    for _ in range(tries):
        i = buf.rfind(b"}", lo, i)
        if i < 0:
            return -1
        j = i + 1
        while j < len(buf) and buf[j] in _WHITESPACE:
            j += 1
        if j < len(buf) and (buf[j] == 44 or (eof and buf[j] == 93)):  # ',' or ']'
            return i + 1
    return -1


def _parse_chunk(buf: bytearray, lo: int, cut: int, path: Path | None = None, offset: int = 0) -> list | None:
    """Parse buf[lo:cut] (whole records with their commas) as a JSON array, bracketing it in place.

    Returns None on a parse error when `path` is None (the caller retries with exact bounds); with `path`, a parse
    error is a DatasetFormatError naming the line.
    """
    saved = buf[lo - 1], buf[cut] if cut < len(buf) else None
    buf[lo - 1] = 91  # '['
    if cut < len(buf):
        buf[cut] = 93  # ']'
    else:
        buf.append(93)
    try:
        view = memoryview(buf)[lo - 1 : cut + 1]
        try:
            return orjson.loads(view)
        except orjson.JSONDecodeError as exc:
            # Python's json (the devkit's parser) also accepts NaN, Infinity and 1e999: parse those, so the
            # geometry checks can name the non-finite field instead of reporting "malformed JSON".
            try:
                return json.loads(bytes(view))
            except ValueError:
                if path is None:
                    return None
                at = offset + lo + max(exc.pos - 1, 0)
                raise DatasetFormatError(f"{path}: malformed JSON at line {_line_of(path, at)} ({exc.msg})") from None
        finally:
            view.release()
    finally:
        buf[lo - 1] = saved[0]
        if saved[1] is None:
            del buf[cut]
        else:
            buf[cut] = saved[1]


def _record_bounds(buf: bytes) -> tuple[np.ndarray, np.ndarray]:
    """Start and end offsets of the complete top-level objects in `buf` (which starts outside any record).

    Works on the positions of quotes and braces only (a few percent of the bytes), so a block costs two byte
    comparisons and some small arrays, not block-sized cumulative sums.
    """
    arr = np.frombuffer(buf, dtype=np.uint8)
    quotes = np.flatnonzero(arr == 34)
    if quotes.size and (arr[np.maximum(quotes - 1, 0)] == 92).any():
        quotes = quotes[~_escaped(arr, quotes)]
    braces = np.flatnonzero((arr == 123) | (arr == 125))
    if braces.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    outside = (np.searchsorted(quotes, braces) & 1) == 0  # an even number of quotes before: not in a string
    braces = braces[outside]
    step = np.where(arr[braces] == 123, 1, -1).astype(np.int64)
    depth = np.cumsum(step)
    ends = braces[(step < 0) & (depth == 0)]
    if ends.size == 0:
        return np.zeros(0, np.int64), ends
    starts = braces[(step > 0) & (depth == 1)]
    return starts[starts < ends[-1]], ends


def _escaped(arr: np.ndarray, quotes: np.ndarray) -> np.ndarray:
    """Which quote positions are escaped: preceded by an odd run of backslashes."""
    escaped = np.zeros(quotes.size, dtype=bool)
    for k in np.flatnonzero((quotes > 0) & (arr[np.maximum(quotes - 1, 0)] == 92)):
        i, run = int(quotes[k]) - 1, 0
        while i >= 0 and arr[i] == 92:
            run += 1
            i -= 1
        escaped[k] = run % 2 == 1
    return escaped


def _line_of(path: Path, offset: int) -> int:
    with open(path, "rb") as fh:
        return fh.read(offset).count(b"\n") + 1
