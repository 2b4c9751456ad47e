"""Box IoU with COCO crowd semantics, computed with the same floating-point operations as pycocotools' `bbIou`.

The order of operations is kept exactly (intersection width = min(x+w) - max(x), union = (det area + gt area) -
intersection), so every IoU is bit-identical to pycocotools' and a match at a threshold's edge goes the same way.
"""

from __future__ import annotations

import numpy as np


def box_iou_xywh(dets_xywh: np.ndarray, gts_xywh: np.ndarray, gt_iscrowd: np.ndarray | None = None) -> np.ndarray:
    """(N, M) float64 IoU between every detection and ground-truth box (pixels, [x, y, w, h]).

    dets_xywh: (N, 4); gts_xywh: (M, 4); gt_iscrowd: (M,) bool or None. Against a crowd box the union is the
    detection's own area (the share of the detection inside the crowd region). Disjoint or zero-area pairs give 0.
    """
    gt_iscrowd = np.zeros(len(gts_xywh), dtype=bool) if gt_iscrowd is None else np.asarray(gt_iscrowd, dtype=bool)
    return paired_iou_xywh(dets_xywh[:, None, :], gts_xywh[None, :, :], gt_iscrowd[None, :])


def paired_iou_xywh(dets_xywh: np.ndarray, gts_xywh: np.ndarray, gt_iscrowd: np.ndarray) -> np.ndarray:
    """(...) float64 IoU of broadcast-aligned pairs: dets_xywh (..., 4), gts_xywh (..., 4), gt_iscrowd (...) bool."""
    dx, dy, dw, dh = np.moveaxis(np.asarray(dets_xywh, dtype=np.float64), -1, 0)
    gx, gy, gw, gh = np.moveaxis(np.asarray(gts_xywh, dtype=np.float64), -1, 0)
    inter_w = np.minimum(dw + dx, gw + gx) - np.maximum(dx, gx)
    inter_h = np.minimum(dh + dy, gh + gy) - np.maximum(dy, gy)
    overlap = (inter_w > 0) & (inter_h > 0)
    inter = inter_w * inter_h
    det_area = dw * dh
    union = np.where(gt_iscrowd, det_area, (det_area + gw * gh) - inter)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(overlap, inter / np.where(overlap, union, 1.0), 0.0)
