"""Depth map encodings: lossless 16-bit PNG (KITTI: metres x 256, 0 = no return) and 8-bit renderings (grey PNGs
for the grey modes, RGB for the colormaps).

The converter renders the 8-bit image from the 16-bit map as written (metres on the 1/256 m grid), so a reader
holding only the 16-bit PNG renders the same pixels (`rendering_from_depth_png`); the depth PNG records the
rendering settings in a tEXt chunk (RENDER_KEY). Writing goes through `png.py` (zlib-ng deflate, Sub filter).
"""

from __future__ import annotations

import json
import threading

import cv2
import numpy as np
from numba import njit

from pointglip_data.convert.png import SUB, encode_png_bgr8, png_bytes, read_text

DEPTH_SCALE = 256.0  # KITTI depth PNG convention: value = round(depth_m * 256); max 255.996 m
# OpenCV's settings, for writers other than ours (the benchmark's reference): zlib level 1.
PNG_PARAMS = [cv2.IMWRITE_PNG_COMPRESSION, 1]
RENDER_KEY = "pointglip:rendering"  # tEXt key: {"image_mode": ..., "render_min_depth": ..., "render_max_depth": ...}
_MODES = ("inverse", "linear", "turbo", "jet")
GREY_MODES = ("inverse", "linear")  # written as 8-bit grey PNGs (colour type 0); the colormaps as 8-bit RGB


def quantise_depth(depth_m: np.ndarray) -> np.ndarray:
    """(H, W) uint16 depth in 1/256 m from float metres (nearest, halves up); 0 stays 0; beyond 255.996 m saturates."""
    d = np.asarray(depth_m, dtype=np.float32)
    return (np.minimum(np.maximum(d, 0.0), 65535.0 / DEPTH_SCALE) * DEPTH_SCALE + 0.5).astype(np.uint16)


@njit(cache=True, nogil=True)
def _quantise1(d):
    """`quantise_depth` of one float32 value (float32 arithmetic, as numpy's)."""
    d = max(d, np.float32(0.0))
    d = min(d, np.float32(65535.0 / DEPTH_SCALE))
    return np.uint16(d * np.float32(DEPTH_SCALE) + np.float32(0.5))


@njit(cache=True, nogil=True)
def _grey_lut(linear, c0, c1):
    """(65536,) uint8: the rendering's grey level of each 16-bit depth value (0 = no return stays 0).

    inverse: value = (1/d - c0) / c1 with c0 = 1/max, c1 = 1/min - 1/max; linear: value = 1 - (d - c0) / c1
    with c0 = min, c1 = max - min; all float32, as numpy computes `render_depth`."""
    one = np.float32(1.0)
    lut = np.zeros(65536, dtype=np.uint8)
    for q in range(1, 65536):
        d = np.float32(q) / np.float32(DEPTH_SCALE)
        if linear:
            value = one - (d - c0) / c1
        else:
            value = (one / d - c0) / c1
        value = min(max(value, np.float32(0.0)), one)
        lut[q] = int(np.rint(value * np.float32(254.0) + one))
    return lut


_COLOURS: dict[tuple[str, float, float], np.ndarray] = {}


@njit(cache=True, nogil=True)
def _tile_rows(depth, tiles, tile, clear, depth_rows, render_rows, colour):
    """Sub-filtered PNG scanlines of the row tiles `tiles` (row * tiles per row + tile, each `tile` px) of the
    (H, W) float32 depth map: 16-bit big-endian into `depth_rows` (H, 1 + 2W) and, if `render_rows` has rows,
    the rendering (`colour[q]` of the 16-bit value q: r | g << 8 | b << 16, see `_colours`) into `render_rows`:
    RGB if it is (H, 1 + 3W), grey (r) if it is (H, 1 + W); with `clear`, zero those bytes instead.

    Both buffers hold zeros outside the tiles (and filter bytes), and so does the map: a zero pixel after a zero
    pixel filters to zero bytes, so only the tiles and the pixel after each run of them (back to zero) are
    written; a run of consecutive tiles of a row is one span. A span is quantised in one pass and filtered in
    another (each pixel's bytes less the previous pixel's): with no value carried from one pixel to the next,
    the compiler vectorises the quantising (the write pass 1.4x the single one that carried it)."""
    h, w = depth.shape
    per_row = (w + tile - 1) // tile
    render = render_rows.shape[0] == h
    px = (render_rows.shape[1] - 1) // w  # the rendering's bytes a pixel: 3 (RGB) or 1 (grey)
    flat = depth.reshape(-1)
    drow = depth_rows.reshape(-1)
    rrow = render_rows.reshape(-1)
    dstride = 1 + 2 * w
    rstride = 1 + px * w
    n = tiles.shape[0]
    q = np.empty(w + 1, dtype=np.int32)  # a span's 16-bit values, q[1 + x] of its pixel x; q[0]: the one before
    c = np.empty(w + 1, dtype=np.int32)  # and their colours
    i = 0
    while i < n:
        # a run of consecutive tiles of one row (the list ascends), as one span of pixels
        y = np.int64(tiles[i]) // per_row
        k = i + 1
        while k < n and np.int64(tiles[k]) == np.int64(tiles[k - 1]) + 1 and np.int64(tiles[k]) // per_row == y:
            k += 1
        a = (np.int64(tiles[i]) - y * per_row) * tile
        e = min((np.int64(tiles[k - 1]) - y * per_row) * tile + tile + 1, w)  # + the pixel back to zero
        i = k
        d0 = y * dstride + 1
        r0 = y * rstride + 1
        if clear:
            drow[d0 + 2 * a : d0 + 2 * e] = 0
            if render:
                rrow[r0 + px * a : r0 + px * e] = 0
            continue
        p = y * w
        m = e - a
        q[0] = np.int32(_quantise1(flat[p + a - 1])) if a > 0 else 0
        src = flat[p + a : p + e]
        for x in range(m):
            q[1 + x] = np.int32(_quantise1(src[x]))
        dst = drow[d0 + 2 * a : d0 + 2 * e]
        for x in range(m):
            dst[2 * x] = ((q[1 + x] >> 8) - (q[x] >> 8)) & 0xFF
            dst[2 * x + 1] = ((q[1 + x] & 0xFF) - (q[x] & 0xFF)) & 0xFF
        if not render:
            continue
        for x in range(m + 1):
            c[x] = np.int32(colour[q[x]])
        if px == 1:
            dst = rrow[r0 + a : r0 + e]
            for x in range(m):
                dst[x] = ((c[1 + x] & 0xFF) - (c[x] & 0xFF)) & 0xFF
            continue
        dst = rrow[r0 + 3 * a : r0 + 3 * e]
        for x in range(m):
            c1 = c[1 + x]
            c0 = c[x]
            dst[3 * x] = ((c1 & 0xFF) - (c0 & 0xFF)) & 0xFF
            dst[3 * x + 1] = (((c1 >> 8) & 0xFF) - ((c0 >> 8) & 0xFF)) & 0xFF
            dst[3 * x + 2] = ((c1 >> 16) - (c0 >> 16)) & 0xFF


class PngRows:
    """Reusable scanline buffers for one map size (one process encoding many maps), kept zero between uses."""

    def __init__(self) -> None:
        self._bufs: dict[tuple[int, int, int], np.ndarray] = {}

    def get(self, h: int, w: int, channels: int) -> np.ndarray:
        """(h, 1 + channels * w) uint8 rows (bytes a pixel: 2 for 16-bit depth, 3 for RGB, 1 for grey)."""
        key = (h, w, channels)
        rows = self._bufs.get(key)
        if rows is None:
            rows = self._bufs[key] = np.zeros((h, 1 + channels * w), dtype=np.uint8)
            rows[:, 0] = SUB
        return rows


_THREAD = threading.local()  # each thread's PngRows for calls that bring none


def _default_rows() -> PngRows:
    rows = getattr(_THREAD, "rows", None)
    if rows is None:
        rows = _THREAD.rows = PngRows()
    return rows


def _all_tiles(h: int, w: int, tile: int) -> np.ndarray:
    return np.arange(h * ((w + tile - 1) // tile), dtype=np.int32)


def _colours(mode: str, min_depth: float, max_depth: float) -> np.ndarray:
    """(65536,) uint32: the rendering's colour of each 16-bit depth value, r | g << 8 | b << 16 (0: black)."""
    if mode not in _MODES:
        raise ValueError(f"unknown image mode {mode!r}")
    key = (mode, float(min_depth), float(max_depth))
    colour = _COLOURS.get(key)
    if colour is None:
        if mode == "linear":
            c0, c1 = np.float32(min_depth), np.float32(max_depth - min_depth)
        else:
            c0, c1 = np.float32(1.0 / max_depth), np.float32(1.0 / min_depth - 1.0 / max_depth)
        bgr = _colour_lut(mode).astype(np.uint32)
        packed = bgr[:, 2] | (bgr[:, 1] << 8) | (bgr[:, 0] << 16)
        packed[0] = 0  # grey 0 (no return) is black in every mode
        colour = _COLOURS[key] = packed[_grey_lut(mode == "linear", c0, c1)]
    return colour


def encode_depth_pngs(
    depth_m: np.ndarray,
    text: dict[str, str] | None = None,
    rendering: tuple[str, float, float] | None = None,
    tiles: np.ndarray | None = None,
    tile: int = 32,
    buffers: PngRows | None = None,
) -> tuple[bytes, bytes | None]:
    """(16-bit depth PNG bytes, 8-bit rendering PNG bytes or None) of a depth map (H, W) float metres.

    The depth PNG holds `quantise_depth` of the map; the rendering (`rendering` = (mode, min, max) depth) is
    `render_depth` of the map that PNG holds, as 8-bit grey (GREY_MODES: its three channels are equal, and any
    reader's colour read gives them back) or RGB (the colormaps). Both come from one compiled pass. `tiles` (the
    splat's list of written row tiles of `tile` px) lets the pass visit only where the map is not zero; None:
    everywhere."""
    d = np.ascontiguousarray(depth_m, dtype=np.float32)
    h, w = d.shape
    buffers = buffers or _default_rows()
    if tiles is None:
        tiles = _all_tiles(h, w, tile)
    depth_rows = buffers.get(h, w, 2)
    grey = rendering is not None and rendering[0] in GREY_MODES
    if rendering is not None:
        colour = _colours(*rendering)
        render_rows = buffers.get(h, w, 1 if grey else 3)
    else:
        colour, render_rows = np.zeros(65536, dtype=np.uint32), np.zeros((0, 1), dtype=np.uint8)
    _tile_rows(d, tiles, tile, False, depth_rows, render_rows, colour)
    try:
        depth_png = png_bytes(depth_rows, w, h, 16, 0, text)
        render_png = png_bytes(render_rows, w, h, 8, 0 if grey else 2, None, grey) if rendering is not None else None
    finally:
        _tile_rows(d, tiles, tile, True, depth_rows, render_rows, colour)
    return depth_png, render_png


def encode_depth_png(depth_m: np.ndarray, text: dict[str, str] | None = None) -> bytes:
    """16-bit PNG bytes of a depth map (H, W) float metres: `quantise_depth`, then png.py's writer."""
    return encode_depth_pngs(depth_m, text)[0]


def _colour_lut(mode: str) -> np.ndarray:
    grey = np.arange(256, dtype=np.uint8)
    if mode in ("inverse", "linear"):
        return np.repeat(grey[:, None], 3, axis=1)
    cmap = {"turbo": cv2.COLORMAP_TURBO, "jet": cv2.COLORMAP_JET}[mode]
    return np.ascontiguousarray(cv2.applyColorMap(grey[:, None], cmap)[:, 0, :])


def encode_rendering_png(depth_m: np.ndarray, mode: str, min_depth: float, max_depth: float) -> bytes:
    """8-bit PNG bytes of `render_depth(dequantised depth)`: the rendering of the map the 16-bit PNG holds, made
    in one compiled pass; grey for GREY_MODES, else RGB (a colour read of it, `cv2.IMREAD_COLOR` or PIL's
    `.convert("RGB")`, equals `render_depth(decode_depth_png(encode_depth_png(d)), ...)`)."""
    png = encode_depth_pngs(depth_m, None, (mode, min_depth, max_depth))[1]
    assert png is not None
    return png


def decode_depth_png(data: bytes | np.ndarray) -> np.ndarray:
    """(H, W) float32 metres from 16-bit PNG bytes; ValueError for anything else (empty, truncated, 8-bit)."""
    buf = np.frombuffer(data, np.uint8)
    try:
        img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED) if buf.size else None
    except cv2.error:
        img = None
    if img is None or img.dtype != np.uint16 or img.ndim != 2:
        raise ValueError("not a 16-bit single-channel PNG")
    return img.astype(np.float32) / DEPTH_SCALE


def render_depth(depth_m: np.ndarray, mode: str, min_depth: float, max_depth: float) -> np.ndarray:
    """(H, W, 3) uint8 BGR rendering of a depth map; pixels without a return are black.

    inverse: grey = 255 * (1/d - 1/max) / (1/min - 1/max), near is bright (the paper's normalised depth map);
    linear: grey falls linearly from min to max depth; turbo / jet: the inverse value through that colormap.
    """
    d = np.asarray(depth_m, dtype=np.float32)
    empty = d <= 0
    with np.errstate(divide="ignore"):
        if mode == "linear":
            value = 1.0 - (d - min_depth) / (max_depth - min_depth)
        else:
            value = (1.0 / d - 1.0 / max_depth) / (1.0 / min_depth - 1.0 / max_depth)
    grey = np.round(np.clip(value, 0.0, 1.0) * 254.0 + 1.0).astype(np.uint8)  # 1..255: 0 is reserved for empty
    grey[empty] = 0
    if mode in ("inverse", "linear"):
        return cv2.merge([grey, grey, grey])
    cmap = {"turbo": cv2.COLORMAP_TURBO, "jet": cv2.COLORMAP_JET}[mode]
    out = cv2.applyColorMap(grey, cmap)
    out[empty] = 0
    return out


def encode_png(img: np.ndarray) -> bytes:
    """PNG bytes of an (H, W, 3) uint8 BGR image (png.py's writer)."""
    return encode_png_bgr8(img)


def rendering_from_depth_png(data: bytes) -> np.ndarray | None:
    """(H, W, 3) uint8 BGR: the 8-bit rendering the converter writes (or would have written) for this 16-bit
    depth PNG, from the rendering settings it records; None if the bytes are not such a depth PNG."""
    text = read_text(data)
    if RENDER_KEY not in text:
        return None
    s = json.loads(text[RENDER_KEY])
    return render_depth(decode_depth_png(data), s["image_mode"], s["render_min_depth"], s["render_max_depth"])
