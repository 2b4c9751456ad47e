"""Compiled kernels of the error analysis (numba, cached on disk): the cross-class IoU pairs of every image.

The plain evaluation path never imports this module (it stays numpy, and starts without numba's import).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def _iou(dx: float, dy: float, dw: float, dh: float, gx: float, gy: float, gw: float, gh: float, crowd: bool) -> float:
    """pycocotools' bbIou on one pair, the same operations in the same order as iou.paired_iou_xywh."""
    inter_w = min(dw + dx, gw + gx) - max(dx, gx)
    inter_h = min(dh + dy, gh + gy) - max(dy, gy)
    if not (inter_w > 0 and inter_h > 0):
        return 0.0
    inter = inter_w * inter_h
    det_area = dw * dh
    union = det_area if crowd else (det_area + gw * gh) - inter
    return inter / union


@njit(cache=True, nogil=True)
def image_pair_iou(
    d_box: np.ndarray, first: np.ndarray, count: np.ndarray, g_order: np.ndarray, g_box: np.ndarray, min_iou: float,
    crowd: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """(det, gt, IoU) of every pair with IoU >= min_iou: detection i against boxes g_order[first[i]:first[i] +
    count[i]] (its image's). d_box (N, 4), g_box (G, 4) [x, y, w, h] float64. Two passes: count, then fill."""
    n = d_box.shape[0]
    total = 0
    for i in range(n):
        for j in range(first[i], first[i] + count[i]):
            g = g_order[j]
            v = _iou(d_box[i, 0], d_box[i, 1], d_box[i, 2], d_box[i, 3],
                     g_box[g, 0], g_box[g, 1], g_box[g, 2], g_box[g, 3], crowd)  # fmt: skip
            if v >= min_iou:
                total += 1
    out_d = np.empty(total, np.int64)
    out_g = np.empty(total, np.int64)
    out_v = np.empty(total, np.float64)
    k = 0
    for i in range(n):
        for j in range(first[i], first[i] + count[i]):
            g = g_order[j]
            v = _iou(d_box[i, 0], d_box[i, 1], d_box[i, 2], d_box[i, 3],
                     g_box[g, 0], g_box[g, 1], g_box[g, 2], g_box[g, 3], crowd)  # fmt: skip
            if v >= min_iou:
                out_d[k] = i
                out_g[k] = g
                out_v[k] = v
                k += 1
    return out_d, out_g, out_v
