"""Splatting projected points into a dense depth map: weighted mean over a window, or nearest-surface z-buffer.

Each point at sub-pixel (u, v) covers the `size_x` x `size_y` pixels whose centres are nearest to it, with a tent
weight (1 - |dx| / rx) (1 - |dy| / ry), rx = size_x / 2 + 0.5, that falls with the distance from the pixel centre
to (u, v). "weighted" accumulates weights and weighted depths and divides (the PointGLIP recipe); "zbuffer" keeps,
per pixel, the nearest point's depth, so foreground edges stay sharp. The kernels are compiled with numba: a
point touches up to 31 x 31 pixels, which numpy can only express with large temporaries.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def _splat_weighted(u, v, depth, width, height, sx, sy):  # noqa: ANN001, ANN202
    acc_w = np.zeros(height * width, dtype=np.float32)
    acc_d = np.zeros(height * width, dtype=np.float32)
    rx = sx / 2.0 + 0.5
    ry = sy / 2.0 + 0.5
    for i in range(u.shape[0]):
        x0 = int(np.floor(u[i] - sx / 2.0 + 0.5))
        y0 = int(np.floor(v[i] - sy / 2.0 + 0.5))
        for jy in range(sy):
            y = y0 + jy
            if y < 0 or y >= height:
                continue
            wy = 1.0 - abs(y + 0.5 - v[i]) / ry
            for jx in range(sx):
                x = x0 + jx
                if x < 0 or x >= width:
                    continue
                w = np.float32(wy * (1.0 - abs(x + 0.5 - u[i]) / rx))
                acc_w[y * width + x] += w
                acc_d[y * width + x] += w * np.float32(depth[i])
    for k in range(height * width):
        if acc_w[k] > 0.0:
            acc_d[k] = acc_d[k] / acc_w[k]
    return acc_d.reshape(height, width)


@njit(cache=True, nogil=True)
def _splat_zbuffer(u, v, depth, width, height, sx, sy):  # noqa: ANN001, ANN202
    out = np.full(height * width, np.inf, dtype=np.float32)
    for i in range(u.shape[0]):
        x0 = int(np.floor(u[i] - sx / 2.0 + 0.5))
        y0 = int(np.floor(v[i] - sy / 2.0 + 0.5))
        d = np.float32(depth[i])
        for jy in range(sy):
            y = y0 + jy
            if y < 0 or y >= height:
                continue
            for jx in range(sx):
                x = x0 + jx
                if x < 0 or x >= width:
                    continue
                if d < out[y * width + x]:
                    out[y * width + x] = d
    for k in range(height * width):
        if out[k] == np.inf:
            out[k] = 0.0
    return out.reshape(height, width)


def splat_depth(
    uv: np.ndarray, depth: np.ndarray, width: int, height: int, size_x: int, size_y: int, mode: str = "weighted"
) -> np.ndarray:
    """Dense depth map (height, width) float32 in metres (0 = no return) from points uv (N, 2) px, depth (N,) m."""
    u = np.ascontiguousarray(uv[:, 0], dtype=np.float64)
    v = np.ascontiguousarray(uv[:, 1], dtype=np.float64)
    d = np.ascontiguousarray(depth, dtype=np.float64)
    if mode == "weighted":
        return _splat_weighted(u, v, d, int(width), int(height), int(size_x), int(size_y))
    if mode == "zbuffer":
        return _splat_zbuffer(u, v, d, int(width), int(height), int(size_x), int(size_y))
    raise ValueError(f"unknown splat mode {mode!r}")
