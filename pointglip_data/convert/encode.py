"""Depth map encodings: lossless 16-bit PNG (KITTI: metres x 256, 0 = no return) and 8-bit renderings.

The converter renders the 8-bit image from the 16-bit map as written (metres on the 1/256 m grid), so a reader
holding only the 16-bit PNG renders the same pixels (`rendering_from_depth_png`); the depth PNG records the
rendering settings in a tEXt chunk (RENDER_KEY). Writing goes through `png.py` (ISA-L deflate, Sub filter).
"""

from __future__ import annotations

import json

import cv2
import numpy as np
from numba import njit

from pointglip_data.convert.png import encode_png_bgr8, png_bytes, read_text

DEPTH_SCALE = 256.0  # KITTI depth PNG convention: value = round(depth_m * 256); max 255.996 m
# OpenCV's settings, for writers other than ours (the benchmark's reference): zlib level 1.
PNG_PARAMS = [cv2.IMWRITE_PNG_COMPRESSION, 1]
RENDER_KEY = "pointglip:rendering"  # tEXt key: {"image_mode": ..., "render_min_depth": ..., "render_max_depth": ...}
_MODES = ("inverse", "linear", "turbo", "jet")


def quantise_depth(depth_m: np.ndarray) -> np.ndarray:
    """(H, W) uint16 depth in 1/256 m from float metres (nearest, halves up); 0 stays 0; beyond 255.996 m saturates."""
    d = np.asarray(depth_m, dtype=np.float32)
    return (np.minimum(np.maximum(d, 0.0), 65535.0 / DEPTH_SCALE) * DEPTH_SCALE + 0.5).astype(np.uint16)


@njit(cache=True, nogil=True)
def _quantise1(d):  # noqa: ANN001, ANN202
    """`quantise_depth` of one float32 value (float32 arithmetic, as numpy's)."""
    d = max(d, np.float32(0.0))
    d = min(d, np.float32(65535.0 / DEPTH_SCALE))
    return np.uint16(d * np.float32(DEPTH_SCALE) + np.float32(0.5))


@njit(cache=True, nogil=True)
def _depth_rows(depth, out):  # noqa: ANN001, ANN202
    """(H, W) float32 metres -> quantised, Sub-filtered big-endian 16-bit PNG scanlines (H, 1 + 2W)."""
    h, w = depth.shape
    for y in range(h):
        out[y, 0] = 1
        hi_prev = 0
        lo_prev = 0
        for x in range(w):
            q = _quantise1(depth[y, x])
            hi = np.int64(q) >> 8
            lo = np.int64(q) & 0xFF
            out[y, 1 + 2 * x] = (hi - hi_prev) & 0xFF
            out[y, 2 + 2 * x] = (lo - lo_prev) & 0xFF
            hi_prev = hi
            lo_prev = lo


@njit(cache=True, nogil=True)
def _rendering_rows(depth, linear, c0, c1, lut, out):  # noqa: ANN001, ANN202
    """(H, W) float32 metres -> Sub-filtered RGB scanlines (H, 1 + 3W) of `render_depth` of the quantised map.

    inverse: value = (1/d - c0) / c1 with c0 = 1/max, c1 = 1/min - 1/max; linear: value = 1 - (d - c0) / c1
    with c0 = min, c1 = max - min; all float32, as numpy computes `render_depth`. lut (256, 3) BGR: grey -> colour.
    """
    h, w = depth.shape
    one = np.float32(1.0)
    for y in range(h):
        out[y, 0] = 1
        r0 = 0
        g0 = 0
        b0 = 0
        for x in range(w):
            q = _quantise1(depth[y, x])
            grey = 0
            if q > 0:
                d = np.float32(q) / np.float32(DEPTH_SCALE)
                if linear:
                    value = one - (d - c0) / c1
                else:
                    value = (one / d - c0) / c1
                value = min(max(value, np.float32(0.0)), one)
                grey = int(np.rint(value * np.float32(254.0) + one))
            if grey == 0:
                b, g, r = 0, 0, 0
            else:
                b, g, r = lut[grey, 0], lut[grey, 1], lut[grey, 2]
            out[y, 1 + 3 * x] = (r - r0) & 0xFF
            out[y, 2 + 3 * x] = (g - g0) & 0xFF
            out[y, 3 + 3 * x] = (b - b0) & 0xFF
            r0 = r
            g0 = g
            b0 = b


def encode_depth_png(depth_m: np.ndarray, text: dict[str, str] | None = None) -> bytes:
    """16-bit PNG bytes of a depth map (H, W) float metres: `quantise_depth`, then png.py's writer."""
    d = np.ascontiguousarray(depth_m, dtype=np.float32)
    h, w = d.shape
    rows = np.empty((h, 1 + 2 * w), dtype=np.uint8)
    _depth_rows(d, rows)
    return png_bytes(rows, w, h, 16, 0, text)


def _colour_lut(mode: str) -> np.ndarray:
    grey = np.arange(256, dtype=np.uint8)
    if mode in ("inverse", "linear"):
        return np.repeat(grey[:, None], 3, axis=1)
    cmap = {"turbo": cv2.COLORMAP_TURBO, "jet": cv2.COLORMAP_JET}[mode]
    return np.ascontiguousarray(cv2.applyColorMap(grey[:, None], cmap)[:, 0, :])


def encode_rendering_png(depth_m: np.ndarray, mode: str, min_depth: float, max_depth: float) -> bytes:
    """8-bit RGB PNG bytes of `render_depth(dequantised depth)`: the rendering of the map the 16-bit PNG holds,
    made in one compiled pass (equal to `encode_png(render_depth(decode_depth_png(encode_depth_png(d)), ...))`)."""
    if mode not in _MODES:
        raise ValueError(f"unknown image mode {mode!r}")
    d = np.ascontiguousarray(depth_m, dtype=np.float32)
    h, w = d.shape
    if mode == "linear":
        c0, c1 = np.float32(min_depth), np.float32(max_depth - min_depth)
    else:
        c0, c1 = np.float32(1.0 / max_depth), np.float32(1.0 / min_depth - 1.0 / max_depth)
    rows = np.empty((h, 1 + 3 * w), dtype=np.uint8)
    _rendering_rows(d, mode == "linear", c0, c1, _colour_lut(mode), rows)
    return png_bytes(rows, w, h, 8, 2, None)


def decode_depth_png(data: bytes | np.ndarray) -> np.ndarray:
    """(H, W) float32 metres from 16-bit PNG bytes."""
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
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
