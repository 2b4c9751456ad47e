"""PCL's PCD point-cloud files (v0.7; v0.6 headers read too), read and written without PCL or Open3D.

Encodings: `ascii` (one point a line), `binary` (little-endian records, one per point) and `binary_compressed`
(uint32 compressed size, uint32 raw size, then an LZF stream of the fields one after another, each over all
points). Fields used: x y z (float, metres; NaN = no reading) and colour as `rgb` or `rgba` (one 32-bit word
0xAARRGGBB, typed F or U: PCL writes the same bits either way) or separate `r g b` bytes; other fields are
skipped. An organized cloud has width x height points, row by row (height 1: unorganized).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pointglip_data.errors import PoseInputError
from pointglip_data.io.atomic import atomic_path
from pointglip_data.pose.lzf import LzfError, lzf_compress, lzf_decompress

ENCODINGS = ("ascii", "binary", "binary_compressed")
_TYPES = {("F", 4): "<f4", ("F", 8): "<f8", ("U", 1): "u1", ("U", 2): "<u2", ("U", 4): "<u4", ("U", 8): "<u8"}
_TYPES.update({("I", 1): "i1", ("I", 2): "<i2", ("I", 4): "<i4", ("I", 8): "<i8"})
_MAX_HEADER_LINES = 64


@dataclass(frozen=True)
class PointCloud:
    """A coloured point cloud as read from a PCD or PLY file.

    points: (N, 3) float32 metres in the sensor frame, NaN rows = no reading; colors: (N, 3) uint8 RGB or None;
    width x height = N (height 1: unorganized; otherwise row-major, N = H * W); viewpoint: (7,) PCD VIEWPOINT
    (tx ty tz qw qx qy qz, the sensor pose in the cloud's frame).
    """

    points: np.ndarray
    colors: np.ndarray | None
    width: int
    height: int
    viewpoint: np.ndarray

    @property
    def organized(self) -> bool:
        return self.height > 1

    @property
    def valid(self) -> np.ndarray:
        """(N,) bool: points with three finite coordinates."""
        return np.all(np.isfinite(self.points), axis=1)


@dataclass(frozen=True)
class _Header:
    fields: list[str]
    sizes: list[int]
    types: list[str]
    counts: list[int]
    width: int
    height: int
    points: int
    viewpoint: np.ndarray
    data: str


LZF_MAX_RATIO = 88  # a 3-byte LZF back reference copies at most 264 bytes


def _parse_header(raw: bytes, where: str) -> tuple[_Header, int]:
    """The header and the byte offset of the body."""
    entries: dict[str, list[str]] = {}
    pos = 0
    for _ in range(_MAX_HEADER_LINES):
        end = raw.find(b"\n", pos)
        if end < 0:
            raise PoseInputError(f"{where}: PCD header ends before its DATA line (not a PCD file?)")
        try:
            line = raw[pos:end].decode("ascii").strip()
        except UnicodeDecodeError:
            raise PoseInputError(f"{where}: not a PCD file (the header is not text)") from None
        pos = end + 1
        if not line or line.startswith("#"):
            continue
        key, *values = line.split()
        entries[key.upper()] = values
        if key.upper() == "DATA":
            break
    else:
        raise PoseInputError(f"{where}: no DATA line in the first {_MAX_HEADER_LINES} header lines (not a PCD file?)")
    for key in ("FIELDS", "SIZE", "TYPE", "WIDTH", "DATA"):
        if key not in entries:
            raise PoseInputError(f"{where}: PCD header has no {key} line")
    fields = entries["FIELDS"]
    n = len(fields)

    def ints(key: str, default: list[int] | None = None) -> list[int]:
        if key not in entries and default is not None:
            return default
        try:
            values = [int(v) for v in entries[key]]
        except ValueError:
            raise PoseInputError(f"{where}: PCD header field {key} must be integers, got {entries[key]}") from None
        return values

    sizes, counts = ints("SIZE"), ints("COUNT", [1] * n)
    types = [t.upper() for t in entries["TYPE"]]
    if not (len(sizes) == len(types) == len(counts) == n) or n == 0:
        raise PoseInputError(f"{where}: PCD header FIELDS, SIZE, TYPE and COUNT have different lengths")
    for f, s, t, c in zip(fields, sizes, types, counts):
        if (t, s) not in _TYPES or c < 1:
            raise PoseInputError(f"{where}: PCD field {f!r} has an unsupported TYPE {t} / SIZE {s} / COUNT {c}")

    def one_int(key: str, default: int | None = None) -> int:
        values = ints(key, None if default is None else [default])
        if len(values) != 1:
            raise PoseInputError(f"{where}: PCD header field {key} must be one integer, got {entries[key] or 'none'}")
        return values[0]

    width = one_int("WIDTH")
    height = one_int("HEIGHT", 1)
    points = one_int("POINTS", width * height)
    if width < 0 or height < 1 or points != width * height:
        raise PoseInputError(f"{where}: PCD header POINTS {points} is not WIDTH {width} x HEIGHT {height}")
    vp = entries.get("VIEWPOINT", ["0", "0", "0", "1", "0", "0", "0"])
    try:
        viewpoint = np.asarray([float(v) for v in vp], dtype=np.float64)
    except ValueError:
        raise PoseInputError(f"{where}: PCD header field VIEWPOINT must be 7 numbers") from None
    if viewpoint.shape != (7,):
        raise PoseInputError(f"{where}: PCD header field VIEWPOINT must be 7 numbers")
    data = entries["DATA"][0].lower() if entries["DATA"] else ""
    if data not in ENCODINGS:
        raise PoseInputError(f"{where}: PCD field DATA is {data!r}; expected one of {', '.join(ENCODINGS)}")
    return _Header(fields, sizes, types, counts, width, height, points, viewpoint, data), pos


def _record_dtype(h: _Header) -> np.dtype:
    names, formats = [], []
    for i, (f, s, t, c) in enumerate(zip(h.fields, h.sizes, h.types, h.counts)):
        names.append(f"{i}_{f}")  # padding fields are all called "_": keep names unique
        formats.append((_TYPES[(t, s)], (c,)) if c > 1 else _TYPES[(t, s)])
    return np.dtype({"names": names, "formats": formats})


def _body(raw: bytes, offset: int, h: _Header, where: str) -> np.ndarray:
    """The points as a structured array (N,) of the header's fields."""
    dtype = _record_dtype(h)
    n = h.points
    if h.data == "ascii":
        text = raw[offset:].decode("ascii", errors="replace").split()
        per_point = sum(h.counts)
        if len(text) < n * per_point:
            raise PoseInputError(
                f"{where}: PCD ascii body has {len(text)} values, expected {n * per_point} ({n} points x {per_point})"
            )
        out = np.empty(n, dtype=dtype)
        table = np.asarray(text[: n * per_point]).reshape(n, per_point)
        col = 0
        for name, c, t in zip(dtype.names, h.counts, h.types):
            cells = table[:, col : col + c]
            col += c
            field = name.split("_", 1)[1]
            try:
                if field in ("rgb", "rgba"):
                    values = _packed_words(cells).view(np.float32) if t == "F" else _packed_words(cells)
                else:
                    values = cells.astype(np.float64 if t == "F" else np.int64)
            except ValueError:
                raise PoseInputError(f"{where}: PCD ascii body has a non-number in field {field!r}") from None
            out[name] = values.reshape(out[name].shape).astype(out[name].dtype)
        return out
    if h.data == "binary":
        need = n * dtype.itemsize
        if len(raw) - offset < need:
            raise PoseInputError(
                f"{where}: PCD binary body is {len(raw) - offset} bytes, expected {need} ({n} points x "
                f"{dtype.itemsize} bytes): truncated"
            )
        return np.frombuffer(raw, dtype=dtype, count=n, offset=offset)
    if len(raw) - offset < 8:
        raise PoseInputError(f"{where}: PCD binary_compressed body has no size words: truncated")
    compressed, size = (int(v) for v in np.frombuffer(raw, dtype="<u4", count=2, offset=offset))
    if size != n * dtype.itemsize:
        raise PoseInputError(
            f"{where}: PCD binary_compressed raw size {size} bytes, expected {n * dtype.itemsize} for {n} points"
        )
    if size > LZF_MAX_RATIO * compressed + 64:  # before allocating `size` bytes for a stream that cannot hold them
        raise PoseInputError(
            f"{where}: PCD binary_compressed body announces {size} bytes from {compressed} compressed, more than "
            f"LZF can expand ({LZF_MAX_RATIO}x): corrupt, or POINTS is wrong"
        )
    stream = raw[offset + 8 : offset + 8 + compressed]
    if len(stream) < compressed:
        raise PoseInputError(
            f"{where}: PCD binary_compressed body is {len(stream)} bytes, {compressed} announced: truncated"
        )
    try:
        flat = lzf_decompress(stream, size) if size else np.zeros(0, np.uint8)
    except LzfError as exc:
        raise PoseInputError(f"{where}: PCD binary_compressed body is corrupt ({exc})") from None
    out = np.empty(n, dtype=dtype)
    start = 0
    for name in dtype.names:  # fields one after another, each over all points
        field_dtype = dtype.fields[name][0]
        nbytes = n * field_dtype.itemsize
        out[name] = np.frombuffer(flat[start : start + nbytes].tobytes(), dtype=field_dtype.base).reshape(
            out[name].shape
        )
        start += nbytes
    return out


def _packed_words(cells: np.ndarray) -> np.ndarray:
    """uint32 colour words from ascii cells: PCL writes rgb as the word's integer value (a float would be NaN for
    opaque colours), older writers as the float holding the bits."""
    words = np.empty(cells.shape, dtype=np.uint32)
    integer = np.char.isdigit(cells)
    words[integer] = cells[integer].astype(np.uint64).astype(np.uint32)
    words[~integer] = cells[~integer].astype(np.float64).astype(np.float32).view(np.uint32)
    return words


def _column(records: np.ndarray, h: _Header, name: str) -> np.ndarray | None:
    for i, f in enumerate(h.fields):
        if f == name:
            return records[f"{i}_{f}"]
    return None


def read_pcd(path: str | os.PathLike[str], require_color: bool = True) -> PointCloud:
    """Read a PCD file (ascii, binary or binary_compressed); PoseInputError naming the file and the field on a
    bad header, a truncated or corrupt body, missing x y z, or (with `require_color`) no colour field."""
    p = Path(path)
    where = str(p)
    if not p.exists():
        raise PoseInputError(f"{where}: point cloud not found")
    if p.is_dir():
        raise PoseInputError(f"{where}: expected a point cloud file, found a folder")
    raw = p.read_bytes()
    h, offset = _parse_header(raw, where)
    records = _body(raw, offset, h, where)
    cols = [_column(records, h, k) for k in ("x", "y", "z")]
    if any(c is None for c in cols):
        raise PoseInputError(f"{where}: PCD field FIELDS is {' '.join(h.fields)}; x, y and z are required")
    points = np.column_stack([np.asarray(c, dtype=np.float32).reshape(h.points) for c in cols])
    colors = _colors(records, h)
    if colors is None and require_color:
        raise PoseInputError(
            f"{where}: PCD field FIELDS is {' '.join(h.fields)}: no colour field (expected rgb, rgba or r g b)"
        )
    return PointCloud(points, colors, h.width, h.height, h.viewpoint)


def _colors(records: np.ndarray, h: _Header) -> np.ndarray | None:
    for name in ("rgb", "rgba"):
        packed = _column(records, h, name)
        if packed is not None:
            words = np.ascontiguousarray(packed).reshape(h.points)
            if words.dtype.itemsize != 4:
                return None
            words = words.view(np.uint32)
            return np.column_stack([(words >> 16) & 255, (words >> 8) & 255, words & 255]).astype(np.uint8)
    channels = [_column(records, h, k) for k in ("r", "g", "b")]
    if all(c is not None for c in channels):
        return np.column_stack([np.asarray(c).reshape(h.points) for c in channels]).clip(0, 255).astype(np.uint8)
    return None


def write_pcd(
    path: str | os.PathLike[str],
    points: np.ndarray,
    colors: np.ndarray | None = None,
    *,
    width: int | None = None,
    height: int = 1,
    encoding: str = "binary_compressed",
    viewpoint: np.ndarray | None = None,
) -> None:
    """Write points (N, 3) metres (NaN = no reading) and colours (N, 3) uint8 RGB as a PCD v0.7 file, fields
    x y z rgb (rgb a float holding the packed 0x00RRGGBB bits, PCL's convention), atomically.

    width x height must be N (height 1: unorganized)."""
    if encoding not in ENCODINGS:
        raise ValueError(f"encoding must be one of {ENCODINGS}, got {encoding!r}")
    pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    n = len(pts)
    width = n if width is None else int(width)
    if width * height != n:
        raise ValueError(f"width {width} x height {height} != {n} points")
    fields = ["x", "y", "z"]
    columns = [pts[:, 0], pts[:, 1], pts[:, 2]]
    if colors is not None:
        rgb = np.asarray(colors, dtype=np.uint8).reshape(n, 3).astype(np.uint32)
        columns.append(((rgb[:, 0] << 16) | (rgb[:, 1] << 8) | rgb[:, 2]).view(np.float32))
        fields.append("rgb")
    vp = np.array([0, 0, 0, 1, 0, 0, 0], dtype=np.float64) if viewpoint is None else np.asarray(viewpoint)
    header = (
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\n"
        f"FIELDS {' '.join(fields)}\nSIZE {' '.join(['4'] * len(fields))}\nTYPE {' '.join(['F'] * len(fields))}\n"
        f"COUNT {' '.join(['1'] * len(fields))}\nWIDTH {width}\nHEIGHT {height}\n"
        f"VIEWPOINT {' '.join(f'{v:g}' for v in vp)}\nPOINTS {n}\nDATA {encoding}\n"
    ).encode("ascii")
    table = np.column_stack(columns).astype(np.float32)  # (N, F)
    if encoding == "ascii":
        lines = []
        for row in table:
            values = [f"{v:.9g}" if np.isfinite(v) else "nan" for v in row[:3]]
            if colors is not None:
                values.append(str(int(row[3:4].view(np.uint32)[0])))  # the word as an integer, as PCL writes it
            lines.append(" ".join(values))
        body = ("\n".join(lines) + ("\n" if lines else "")).encode("ascii")
    elif encoding == "binary":
        body = table.tobytes()
    else:
        raw = np.ascontiguousarray(table.T).tobytes()  # fields one after another
        stream = lzf_compress(raw)
        body = np.array([len(stream), len(raw)], dtype="<u4").tobytes() + stream
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(header + body)
