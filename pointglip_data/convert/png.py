"""A minimal standard PNG writer for depth maps: 16-bit grey, 8-bit grey and 8-bit RGB, one IDAT, deflated with zlib-ng.

Measured in tools/bench_convert.py (encoders): OpenCV's libpng + zlib level 1 spends ~20 ms on a 1600x900
16-bit map; most of it is zlib on 2.8 MB of mostly zero rows. zlib-ng's level 2 (the `zlib-ng` package, a zlib
stream any inflater reads) does the same rows several times faster and smaller, and the rows are built (quantised,
byte-swapped, filtered) in one compiled pass (`encode._tile_rows`). Every row uses the Sub filter (type 1): of
None, Sub and Up it is the smallest, and its rows need nothing but the row itself (Paeth would make the depth rows
~15 % smaller at the same deflate time, but it reads the row above, which the pass over the splat's tiles does
not). 8-bit grey rows are deflated with runs only (Z_RLE: ~10 % faster and ~5 % smaller than level 2 there; on
the 16-bit rows it is larger). A tEXt chunk may carry key/value text (convert records how to render a depth PNG).

The deflater must be a function of its input alone: a rerun of convert must give the same bytes. ISA-L (faster on
these rows) is not: in some processes it picks other, equally valid matches for a few buffers in a few hundred
(tools/check_deflate_determinism.py), so it is not used.
"""

from __future__ import annotations

import struct
import zlib

import numpy as np
from numba import njit
from zlib_ng import zlib_ng as _deflater

LEVEL = 2  # deflate_fast with dynamic Huffman codes: smaller than level 1 here, and ~2.5x zlib's level 1 speed

SIGNATURE = b"\x89PNG\r\n\x1a\n"
SUB = 1


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(data, zlib.crc32(kind)))


def png_bytes(
    rows: np.ndarray,
    width: int,
    height: int,
    bit_depth: int,
    colour_type: int,
    text: dict | None,
    runs_only: bool = False,
) -> bytes:
    """A PNG file from filtered scanlines `rows` (height, 1 + row bytes) uint8 (filter byte first). `runs_only`:
    deflate with matches at distance 1 only (zlib's Z_RLE), for 8-bit grey rows, where it is smaller and faster."""
    header = struct.pack(">IIBBBBB", width, height, bit_depth, colour_type, 0, 0, 0)
    parts = [SIGNATURE, _chunk(b"IHDR", header)]
    for key, value in (text or {}).items():
        parts.append(_chunk(b"tEXt", key.encode("latin-1") + b"\0" + value.encode("latin-1")))
    if runs_only:
        deflater = _deflater.compressobj(LEVEL, _deflater.DEFLATED, 15, 8, _deflater.Z_RLE)
        parts.append(_chunk(b"IDAT", deflater.compress(rows) + deflater.flush()))
    else:
        parts.append(_chunk(b"IDAT", _deflater.compress(rows, LEVEL)))
    parts.append(_chunk(b"IEND", b""))
    return b"".join(parts)


@njit(cache=True, nogil=True)
def _rows_bgr8(img, out):
    """(H, W, 3) uint8 BGR -> Sub-filtered RGB scanlines (H, 1 + 3W)."""
    h, w, _ = img.shape
    for y in range(h):
        out[y, 0] = SUB
        r0 = 0
        g0 = 0
        b0 = 0
        for x in range(w):
            b = img[y, x, 0]
            g = img[y, x, 1]
            r = img[y, x, 2]
            out[y, 1 + 3 * x] = (r - r0) & 0xFF
            out[y, 2 + 3 * x] = (g - g0) & 0xFF
            out[y, 3 + 3 * x] = (b - b0) & 0xFF
            r0 = r
            g0 = g
            b0 = b


def encode_png_bgr8(img: np.ndarray, text: dict | None = None) -> bytes:
    """PNG bytes of a (H, W, 3) uint8 BGR image (OpenCV's channel order; stored as RGB, as cv2.imencode does)."""
    img = np.ascontiguousarray(img, dtype=np.uint8)
    h, w, c = img.shape
    if c != 3:
        raise ValueError(f"expected 3 channels, got {c}")
    rows = np.empty((h, 1 + 3 * w), dtype=np.uint8)
    _rows_bgr8(img, rows)
    return png_bytes(rows, w, h, 8, 2, text)


def read_text(data: bytes) -> dict[str, str]:
    """The tEXt entries of PNG bytes (the chunks before the image data); {} when there are none."""
    out: dict[str, str] = {}
    if not data.startswith(SIGNATURE):
        return out
    pos = len(SIGNATURE)
    while pos + 8 <= len(data):
        length, kind = struct.unpack(">I4s", data[pos : pos + 8])
        if kind in (b"IDAT", b"IEND"):
            break
        if kind == b"tEXt":
            key, _, value = data[pos + 8 : pos + 8 + length].partition(b"\0")
            out[key.decode("latin-1")] = value.decode("latin-1")
        pos += 12 + length
    return out
