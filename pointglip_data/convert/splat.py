"""Splatting projected points into a dense depth map: weighted mean over a window, or nearest-surface z-buffer.

Each point at sub-pixel (u, v) covers the `size_x` x `size_y` pixels whose centres are nearest to it, with a tent
weight (1 - |dx| / rx) (1 - |dy| / ry), rx = size_x / 2 + 0.5, that falls with the distance from the pixel centre
to (u, v). "weighted" accumulates weights and weighted depths and divides (the PointGLIP recipe); "zbuffer" keeps,
per pixel, the nearest point's depth, so foreground edges stay sharp. The kernels are compiled with numba: a
point touches up to 31 x 31 pixels, which numpy can only express with large temporaries (see kernels.py).
"""

from __future__ import annotations

import numpy as np

from pointglip_data.convert.kernels import (
    WEIGHTED,
    ZBUFFER,
    accumulator_size,
    no_table,
    splat_into,
    stream_aligned_zeros,
    tiles_size,
)

MODES = {"weighted": WEIGHTED, "zbuffer": ZBUFFER}


def splat_depth(
    uv: np.ndarray, depth: np.ndarray, width: int, height: int, size_x: int, size_y: int, mode: str = "weighted"
) -> np.ndarray:
    """Dense depth map (height, width) float32 in metres (0 = no return) from points uv (N, 2) px, depth (N,) m."""
    if mode not in MODES:
        raise ValueError(f"unknown splat mode {mode!r}")
    u = np.ascontiguousarray(uv[:, 0], dtype=np.float64)
    v = np.ascontiguousarray(uv[:, 1], dtype=np.float64)
    d = np.ascontiguousarray(depth, dtype=np.float64)
    out = stream_aligned_zeros(int(height), int(width))
    acc = np.zeros(accumulator_size(int(width), int(height)), dtype=np.float32)
    tiles = np.empty(tiles_size(int(width), int(height)), dtype=np.int32)
    w, h, sx, sy = int(width), int(height), int(size_x), int(size_y)
    splat_into(u, v, d, w, h, sx, sy, MODES[mode], acc, tiles, out.reshape(-1), no_table())
    return out
