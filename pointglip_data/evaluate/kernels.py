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


@njit(cache=True, nogil=True)
def bootstrap_class_ap(
    weights: np.ndarray, class_ptr: np.ndarray, mixed_image: np.ndarray, mixed_state: np.ndarray,
    gap_ptr: np.ndarray, fp_image: np.ndarray, tp_code: int, fp_code: int, gt_ptr: np.ndarray, gt_image: np.ndarray,
    gt_count: np.ndarray, recall_thresholds: np.ndarray, max_events: int,
) -> np.ndarray:  # fmt: skip
    """(B, T, K) AP per replicate, IoU threshold and class (NaN: no counted ground truth in that replicate).

    weights (B, I) int: how often each image was drawn; a drawn image counts `weight` times (the same as repeating
    it). The detections of class k, sorted as COCOeval.accumulate sorts them and cut after the class's last true
    positive, are split in two: the `mixed` ones m in class_ptr[k]:class_ptr[k + 1] (a true positive at some
    threshold; mixed_state (M, T) int8 codes, mixed_image (M,)) and, before mixed detection m, the detections that
    are false positives at every threshold, images fp_image[gap_ptr[m]:gap_ptr[m + 1]] (most detections: summed
    once for all thresholds). Class k's counted ground truth: gt_count[j] boxes on image gt_image[j] for j in
    gt_ptr[k]:gt_ptr[k + 1]. Precision tp / (fp + tp + eps) at each true positive, its running maximum from the
    right, read at the first true positive whose recall reaches each recall point: with all weights 1 these are
    pycocotools' numbers."""
    num_rep = weights.shape[0]
    num_iou = mixed_state.shape[1]
    num_cls = class_ptr.size - 1
    num_rec = recall_thresholds.size
    eps = np.spacing(1.0)
    out = np.full((num_rep, num_iou, num_cls), np.nan)
    tpw = np.zeros(num_iou)
    fpw = np.zeros(num_iou)
    nev = np.zeros(num_iou, np.int64)
    ev_pr = np.empty((num_iou, max(max_events, 1)))
    ev_rc = np.empty((num_iou, max(max_events, 1)))
    for b in range(num_rep):
        w = weights[b]
        for k in range(num_cls):
            npig = 0.0
            for j in range(gt_ptr[k], gt_ptr[k + 1]):
                npig += w[gt_image[j]] * gt_count[j]
            if npig == 0:
                continue
            tpw[:] = 0.0
            fpw[:] = 0.0
            nev[:] = 0
            shared_fp = 0.0  # weight of the detections so far that are false positives at every threshold
            for m in range(class_ptr[k], class_ptr[k + 1]):
                gap = 0
                for j in range(gap_ptr[m], gap_ptr[m + 1]):
                    gap += w[fp_image[j]]
                shared_fp += gap
                wd = w[mixed_image[m]]
                if wd == 0:
                    continue
                for t in range(num_iou):
                    s = mixed_state[m, t]
                    if s == tp_code:
                        tpw[t] += wd
                        e = nev[t]
                        ev_pr[t, e] = tpw[t] / ((fpw[t] + shared_fp) + tpw[t] + eps)
                        ev_rc[t, e] = tpw[t] / npig
                        nev[t] = e + 1
                    elif s == fp_code:
                        fpw[t] += wd
            for t in range(num_iou):
                n = nev[t]
                mx = 0.0
                for e in range(n - 1, -1, -1):
                    if ev_pr[t, e] > mx:
                        mx = ev_pr[t, e]
                    ev_pr[t, e] = mx
                total = 0.0
                e = 0
                for r in range(num_rec):
                    while e < n and ev_rc[t, e] < recall_thresholds[r]:
                        e += 1
                    if e < n:
                        total += ev_pr[t, e]
                out[b, t, k] = total / num_rec
    return out
