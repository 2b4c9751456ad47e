"""A columnar cache of a table folder: the loaded, validated and indexed tables as memory-mapped Arrow IPC files.

The JSON tables never change, yet every command parsed them again (80 s and 2.9 GB at v1.0-trainval size). The first
open of a folder writes what `open_dataset` builds (each table's columns, its token index, the reader's reverse
indexes and the validation findings) to one Arrow IPC file per table; later opens memory-map those files and parse
nothing, so only the pages a command touches are ever read.

An entry is keyed by the toolkit version, this format's version and, for each of the 13 JSON files, its size,
mtime and a BLAKE2 hash of its first and last `EDGE_BYTES` bytes; a changed table gives another key, so a stale
entry is never served (it is removed once the new one is in place). Entries are built in a temporary folder and
renamed into place, so a reader sees a whole entry or none; two processes building the same entry at once both
finish and one rename wins. An entry that fails to open (truncated, overwritten, a file missing or of another
size) is removed and rebuilt with a warning. A flipped byte inside column data is not detected: checking every
byte would cost what the cache saves. Entries are not flushed to disk (fsync) before the rename, which would double
the first open's wall time: after a power cut (not a killed process), delete the cache folder.

Where: `VERSION/.pointglip-cache/` when that folder can be written (by its permission bits, for root too), else
the user cache directory (`$XDG_CACHE_HOME/pointglip-data/tables/`, `~/.cache/...` by default).
`POINTGLIP_CACHE_DIR` (or the commands' `--cache-dir`) chooses the folder, `POINTGLIP_NO_CACHE=1` (`--no-cache`)
turns the cache off.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import secrets
import shutil
import warnings
from collections.abc import Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from pointglip_data import __version__
from pointglip_data.errors import PointglipWarning
from pointglip_data.io.atomic import pid_alive
from pointglip_data.nuscenes.tables import TABLE_NAMES, TABLES, Table, TokenLists
from pointglip_data.nuscenes.validate import REPAIRED_FIELDS, Problem

if TYPE_CHECKING:
    import pyarrow as pa

CACHE_FORMAT = 2  # bump when the layout of an entry changes (2: columns and validated parts in two files)
CACHE_DIR_ENV = "POINTGLIP_CACHE_DIR"
NO_CACHE_ENV = "POINTGLIP_NO_CACHE"
IN_PLACE_FOLDER = ".pointglip-cache"
EDGE_BYTES = 1 << 16
ENTRY_PREFIX = "tables-"
TMP_PREFIX = ".tmp-"
MANIFEST = "manifest.json"

# Columns an entry adds to a table's own: its token index, and the reader's indexes of the table's length.
INDEX_COLUMNS = ("__order", "__sorted_token", "__sorted_key")
READER_PREFIX = "__reader."


@dataclass(frozen=True)
class CacheInfo:
    """Which cache an open used: `state` is hit, built, rebuilt (a corrupt entry replaced), off or unavailable."""

    state: str
    path: Path | None = None
    bytes: int = 0
    reason: str = ""

    def as_dict(self) -> dict[str, Any]:
        path = None if self.path is None else str(self.path)
        return {"state": self.state, "path": path, "bytes": self.bytes, "reason": self.reason}


@dataclass(frozen=True)
class CachedTables:
    """What an entry holds: the tables (with their token indexes set), the reader's indexes, the findings."""

    tables: dict[str, Table]
    reader_indexes: dict[str, np.ndarray]
    problems: list[Problem]
    info: CacheInfo


def cache_enabled(cache: bool | None) -> bool:
    """`cache` when given, else on unless $POINTGLIP_NO_CACHE is set to something other than 0/false/no/empty."""
    if cache is not None:
        return cache
    return os.environ.get(NO_CACHE_ENV, "").strip().lower() in ("", "0", "false", "no")


def cache_home() -> Path:
    """The user cache folder for tables: $XDG_CACHE_HOME/pointglip-data/tables (default ~/.cache/...)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "pointglip-data" / "tables"


def chosen_cache_dir(cache_dir: str | os.PathLike[str] | None) -> str | os.PathLike[str] | None:
    """The folder the user chose: the argument, else $POINTGLIP_CACHE_DIR; None for the default places."""
    return cache_dir if cache_dir is not None else os.environ.get(CACHE_DIR_ENV) or None


def candidate_parents(table_root: Path, cache_dir: str | os.PathLike[str] | None) -> list[Path]:
    """Folders an entry of `table_root` may live in, in order of preference.

    An explicit folder (argument, then $POINTGLIP_CACHE_DIR) is the only candidate; otherwise the table folder's own
    `.pointglip-cache`, then the user cache folder. Shared folders get a subfolder per table folder, so the stale
    entries removed there are only this folder's.
    """
    chosen = chosen_cache_dir(cache_dir)
    per_root = hashlib.sha256(str(table_root.resolve()).encode()).hexdigest()[:16]
    if chosen is not None:
        return [Path(chosen) / per_root]
    home = cache_home() / per_root
    return [table_root / IN_PLACE_FOLDER, home] if _writable(table_root) else [home]


def _writable(folder: Path) -> bool:
    """Whether `folder` is meant to be written: its permission bits say so, for root too (root may write where
    the bits forbid it, but a dataroot without write bits is one its owner wants left alone)."""
    if os.name == "posix" and os.geteuid() == 0:
        try:
            return bool(folder.stat().st_mode & 0o222)
        except OSError:
            return False
    return os.access(folder, os.W_OK)


def table_key(table_root: Path) -> str:
    """The key of the folder's 13 tables as they are now: toolkit and format version, and per file its size,
    mtime and the BLAKE2 hash of its first and last EDGE_BYTES bytes. Missing files give no key (None-safe: the
    caller parses, and the parse names the missing table)."""
    h = hashlib.blake2b(digest_size=20)
    h.update(f"pointglip-data {__version__} cache {CACHE_FORMAT}\n".encode())
    for name in TABLE_NAMES:
        path = table_root / f"{name}.json"
        st = path.stat()
        h.update(f"{name} {st.st_size} {st.st_mtime_ns}\n".encode())
        with open(path, "rb") as fh:
            h.update(fh.read(EDGE_BYTES))
            if st.st_size > EDGE_BYTES:
                fh.seek(max(EDGE_BYTES, st.st_size - EDGE_BYTES))
                h.update(fh.read(EDGE_BYTES))
    return h.hexdigest()


def open_cached(table_root: Path, key: str, parents: list[Path]) -> tuple[CachedTables | None, bool]:
    """(the entry for `key` in the first parent that holds one or None, whether a broken entry was found). A broken
    entry is removed with a warning; the caller rebuilds it."""
    for parent in parents:
        entry = parent / f"{ENTRY_PREFIX}{key}"
        if not entry.is_dir():
            continue
        try:
            return _read_entry(entry, table_root), False
        except Exception as exc:  # noqa: BLE001 - whatever fails in reading an entry, the answer is to rebuild it
            warnings.warn(
                f"{entry}: table cache unreadable ({_reason(exc)}); rebuilding it from the JSON tables",
                PointglipWarning,
                stacklevel=3,
            )
            shutil.rmtree(entry, ignore_errors=True)
            return None, True
    return None, False


class EntryBuilder:
    """Writes one entry while the tables are parsed.

    Each table's columns go to `TABLE.arrow` as soon as the table is loaded, in a thread, so the writing (which waits
    on the disk and releases the GIL) overlaps the next table's parse; the columns validation may repair in place
    (`validate.REPAIRED_FIELDS`), the token index and the reader's indexes go to `TABLE.final.arrow` once
    validation has run (`finish`). Nothing is visible before the final rename.
    """

    def __init__(self, parent: Path, tmp: Path, key: str) -> None:
        self.parent, self.tmp, self.key = parent, tmp, key
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="table-cache")
        self._written: list[Future[tuple[str, dict[str, Any]]]] = []

    @classmethod
    def start(cls, parents: list[Path], key: str, *, explicit: bool = False) -> EntryBuilder | CacheInfo:
        """A builder in the first parent that can be written, else CacheInfo 'unavailable' (with a warning when
        `explicit`: the folder was chosen by the user; the default places fail quietly and info shows it)."""
        reasons = []
        for parent in parents:
            tmp = parent / f"{TMP_PREFIX}{os.getpid()}-{secrets.token_hex(4)}"
            try:
                parent.mkdir(parents=True, exist_ok=True)
                tmp.mkdir()
            except OSError as exc:
                reasons.append(f"{parent}: {exc.strerror or exc}")
                continue
            return cls(parent, tmp, key)
        info = CacheInfo(
            "unavailable", None, 0, "no folder to write it in (" + "; ".join(reasons) + "); see --cache-dir"
        )
        if explicit:
            warnings.warn(f"table cache not written: {info.reason}", PointglipWarning, stacklevel=3)
        return info

    def add_table(self, table: Table) -> None:
        """Queue the table's columns, less those validation may repair, for writing."""
        columns = {f: v for f, v in table.columns.items() if f not in REPAIRED_FIELDS}
        self._written.append(self._pool.submit(_write_batch, self.tmp / f"{table.name}.arrow", table, columns, {}))

    def finish(
        self,
        tables: Mapping[str, Table],
        reader_indexes: Mapping[str, tuple[str, np.ndarray]],
        problems: list[Problem],
    ) -> CacheInfo:
        """Write the validated rest and put the entry in place; 'unavailable' if the disk refused (the reader is
        unaffected)."""
        entry = self.parent / f"{ENTRY_PREFIX}{self.key}"
        try:
            files = dict(f.result() for f in self._written)
            for name in TABLE_NAMES:
                table = tables[name]
                order, sorted_tokens, sorted_keys = table._index
                extra = {"__order": order, "__sorted_token": sorted_tokens}
                if sorted_keys is not None:
                    extra["__sorted_key"] = sorted_keys
                extra |= {f"{READER_PREFIX}{k}": arr for k, (owner, arr) in reader_indexes.items() if owner == name}
                repaired = {f: v for f, v in table.columns.items() if f in REPAIRED_FIELDS}
                file, meta = _write_batch(self.tmp / f"{name}.final.arrow", table, repaired, extra)
                files[file] = meta
            manifest = {
                "toolkit_version": __version__,
                "cache_format": CACHE_FORMAT,
                "key": self.key,
                "files": dict(sorted(files.items())),
                "problems": [{"level": p.level, "message": p.message} for p in problems],
            }
            (self.tmp / MANIFEST).write_text(json.dumps(manifest, indent=1))
            # No fsync: the rename makes the entry whole for every process (a killed one included); only a power
            # cut can leave unflushed pages, and flushing 1.9 GB at trainval size costs tens of seconds.
            try:
                os.rename(self.tmp, entry)
            except OSError:
                if not entry.is_dir():
                    raise
                shutil.rmtree(self.tmp, ignore_errors=True)  # another process put the same entry in place first
        except OSError as exc:  # a full disk, a folder removed under us: no cache this time
            self.abort()
            return CacheInfo("unavailable", None, 0, f"{self.parent}: {exc.strerror or exc}")
        except Exception as exc:  # noqa: BLE001 - the cache must never fail an open: the tables are in memory
            self.abort()
            warnings.warn(f"table cache not written ({_reason(exc)})", PointglipWarning, stacklevel=3)
            return CacheInfo("unavailable", None, 0, f"{self.parent}: {_reason(exc)}")
        finally:
            self._pool.shutdown(wait=True)
        _remove_stale(self.parent, keep=entry.name)
        return CacheInfo("built", entry, _size(entry))

    def abort(self) -> None:
        """Stop and remove what was written (the tables had errors, or the parse failed)."""
        for f in self._written:
            f.cancel()
        self._pool.shutdown(wait=True)
        shutil.rmtree(self.tmp, ignore_errors=True)


def _write_batch(
    path: Path, table: Table, columns: Mapping[str, Any], extra: Mapping[str, np.ndarray]
) -> tuple[str, dict[str, Any]]:
    """Write `columns` (fields of `table`) and `extra` (arrays of its length) as one Arrow IPC record batch; returns
    (file name, its manifest record)."""
    import pyarrow as pa

    arrays, fields = [], []

    def add(name: str, value: Any, kind: str) -> None:
        arr, meta = _to_arrow(value, kind)
        arrays.append(arr)
        fields.append(pa.field(name, arr.type, metadata={"kind": kind, **meta}))

    for f in TABLES[table.name]:
        if f.name in columns:
            value = columns[f.name]
            kind = "object" if isinstance(value, np.ndarray) and value.dtype == object else _column_kind(f.kind)
            add(f.name, value, kind)
    for name, value in extra.items():
        add(name, value, "array")
    schema = pa.schema(fields, metadata={"rows": str(len(table))})
    batch = pa.RecordBatch.from_arrays(arrays, schema=schema)
    with pa.OSFile(str(path), "wb") as sink, pa.ipc.new_file(sink, batch.schema) as writer:
        writer.write_batch(batch)
    return path.name, {"rows": len(table), "bytes": path.stat().st_size, "edges": _edges_hash(path)}


def _column_kind(field_kind: str) -> str:
    return {"text": "text", "refs": "refs"}.get(field_kind, "array")


def _to_arrow(value: Any, kind: str) -> tuple[pa.Array, dict[str, str]]:
    """A column as an Arrow array whose buffers numpy can map back without a copy, and what restores it."""
    import pyarrow as pa

    if kind in ("text", "object"):
        return pa.array(list(value), type=pa.large_string()), {}
    if kind == "refs":
        values, width = _flat_bytes(value.values)
        inner = pa.FixedSizeListArray.from_arrays(pa.array(values), width)
        return pa.LargeListArray.from_arrays(pa.array(value.offsets), inner), {"width": str(width)}
    arr = np.ascontiguousarray(value)
    if arr.dtype.kind == "S":
        flat, width = _flat_bytes(arr)
        return pa.FixedSizeListArray.from_arrays(pa.array(flat), width), {"dtype": arr.dtype.str}
    item = int(np.prod(arr.shape[1:], dtype=np.int64))
    flat_arr = arr.reshape(-1)
    if arr.dtype.kind == "b":
        flat_arr = flat_arr.view(np.uint8)  # Arrow packs booleans into bits; bytes map back as they are
    meta = {"dtype": arr.dtype.str, "shape": json.dumps(list(arr.shape[1:]))}
    if arr.ndim == 1:
        return pa.array(flat_arr), meta
    return pa.FixedSizeListArray.from_arrays(pa.array(flat_arr), item), meta


def _flat_bytes(arr: np.ndarray) -> tuple[np.ndarray, int]:
    """(the bytes of a fixed-width bytes array as flat uint8, the width)."""
    return np.ascontiguousarray(arr).view(np.uint8).reshape(-1), arr.dtype.itemsize


def _edges_hash(path: Path) -> str:
    size = path.stat().st_size
    h = hashlib.blake2b(digest_size=16)
    with open(path, "rb") as fh:
        h.update(fh.read(EDGE_BYTES))
        if size > EDGE_BYTES:
            fh.seek(max(EDGE_BYTES, size - EDGE_BYTES))
            h.update(fh.read(EDGE_BYTES))
    return h.hexdigest()


# ---------------------------------------------------------------------------------------------------- reading


def _read_entry(entry: Path, table_root: Path) -> CachedTables:
    manifest = json.loads((entry / MANIFEST).read_text())
    if manifest.get("cache_format") != CACHE_FORMAT or manifest.get("toolkit_version") != __version__:
        raise ValueError("written by another version")
    tables: dict[str, Table] = {}
    reader_indexes: dict[str, np.ndarray] = {}
    for name in TABLE_NAMES:
        found: dict[str, Any] = {}
        rows = -1
        for file in (f"{name}.arrow", f"{name}.final.arrow"):
            rows = _read_batch(entry / file, manifest["files"][file], found)
        index = {k: found.pop(k) for k in [k for k in found if k in INDEX_COLUMNS]}
        reader_indexes |= {
            k[len(READER_PREFIX) :]: found.pop(k) for k in [k for k in found if k.startswith(READER_PREFIX)]
        }
        columns = {f.name: found[f.name] for f in TABLES[name] if f.name in found}  # the table's field order
        table = Table(name, table_root / f"{name}.json", columns, rows)
        table.__dict__["_index"] = (index["__order"], index["__sorted_token"], index.get("__sorted_key"))
        tables[name] = table
    problems = [Problem(p["level"], p["message"]) for p in manifest["problems"]]
    return CachedTables(tables, reader_indexes, problems, CacheInfo("hit", entry, _size(entry)))


def _read_batch(path: Path, expect: Mapping[str, Any], into: dict[str, Any]) -> int:
    """Map one Arrow file of an entry into `into` (column name -> value), after checking it is the file that was
    written (size, edge hash, rows); returns its row count."""
    import pyarrow as pa

    size = path.stat().st_size
    if size != expect["bytes"]:
        raise ValueError(f"{path.name} is {size} bytes, {expect['bytes']} were written")
    if _edges_hash(path) != expect["edges"]:
        raise ValueError(f"{path.name} is not the file that was written")
    reader = pa.ipc.open_file(pa.memory_map(str(path), "r"))
    rows = int((reader.schema.metadata or {}).get(b"rows", b"-1"))
    if rows != expect["rows"]:
        raise ValueError(f"{path.name} has {rows} rows, {expect['rows']} were written")
    batch = reader.get_batch(0)
    for i, field in enumerate(batch.schema):
        into[field.name] = _from_arrow(batch.column(i), field.metadata or {})
    return rows


def _from_arrow(col: pa.Array, meta: Mapping[bytes, bytes]) -> Any:
    """Undo `_to_arrow`: numpy views of the mapped buffers (read-only), lists for text."""
    kind = meta.get(b"kind", b"array").decode()
    if kind == "text":
        return col.to_pylist()
    if kind == "object":
        return np.array(col.to_pylist(), dtype=object)
    if kind == "refs":
        width = int(meta[b"width"])
        offsets = _buffer_view(col.offsets, np.dtype(np.int64))  # not .to_numpy(): its first call imports pandas
        values = _buffer_view(col.values.values, np.dtype(np.uint8)).view(f"S{width}")
        return TokenLists(values, offsets)
    dtype = np.dtype(meta[b"dtype"].decode())
    if dtype.kind == "S":
        return _buffer_view(col.values, np.dtype(np.uint8)).view(dtype)
    shape = tuple(json.loads(meta[b"shape"]))
    flat = col.values if shape else col
    storage = np.dtype(np.uint8) if dtype.kind == "b" else dtype
    arr = _buffer_view(flat, storage)
    if dtype.kind == "b":
        arr = arr.view(bool)
    return arr.reshape((len(col), *shape))


def _buffer_view(arr: pa.Array, dtype: np.dtype) -> np.ndarray:
    """The values of a primitive Arrow array with no nulls, as a numpy view of its (mapped) data buffer."""
    if arr.null_count:
        raise ValueError("a column holds nulls")
    data = arr.buffers()[1]
    if data is None:
        return np.zeros(0, dtype)
    return np.frombuffer(data, dtype=dtype, count=len(arr), offset=arr.offset * dtype.itemsize)


# ---------------------------------------------------------------------------------------------------- upkeep


def _remove_stale(parent: Path, keep: str) -> None:
    """Remove this folder's other entries (older keys) and temporary folders of processes no longer running."""
    with contextlib.suppress(OSError):
        for p in parent.iterdir():
            if p.name.startswith(ENTRY_PREFIX) and p.name != keep:
                shutil.rmtree(p, ignore_errors=True)
            elif p.name.startswith(TMP_PREFIX) and not _pid_alive_of(p.name[len(TMP_PREFIX) :].split("-")[0]):
                shutil.rmtree(p, ignore_errors=True)


def _pid_alive_of(pid: str) -> bool:
    return pid.isdigit() and pid_alive(int(pid))


def _size(entry: Path) -> int:
    with contextlib.suppress(OSError):
        return sum(p.stat().st_size for p in entry.iterdir())
    return 0


def _reason(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    return text[:200]
