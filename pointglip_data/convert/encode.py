"""Depth map encodings: lossless 16-bit PNG (KITTI: metres x 256, 0 = no return) and 8-bit renderings."""

from __future__ import annotations

import cv2
import numpy as np

DEPTH_SCALE = 256.0  # KITTI depth PNG convention: value = round(depth_m * 256); max 255.996 m
# Measured in tools/bench_convert.py (encoders): sparse depth maps are mostly zeros, so zlib level 1 with the
# default filter is both fast and small; higher levels cost 2-4x the time for a few percent of size.
PNG_PARAMS = [cv2.IMWRITE_PNG_COMPRESSION, 1]


def quantise_depth(depth_m: np.ndarray) -> np.ndarray:
    """(H, W) uint16 depth in 1/256 m from float metres (nearest, halves up); 0 stays 0; beyond 255.996 m saturates."""
    d = np.asarray(depth_m, dtype=np.float32)
    return (np.minimum(np.maximum(d, 0.0), 65535.0 / DEPTH_SCALE) * DEPTH_SCALE + 0.5).astype(np.uint16)


def encode_depth_png(depth_m: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", quantise_depth(depth_m), PNG_PARAMS)
    if not ok:  # pragma: no cover - OpenCV failure
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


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
    ok, buf = cv2.imencode(".png", img, PNG_PARAMS)
    if not ok:  # pragma: no cover
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()
