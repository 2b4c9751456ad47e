"""2D boxes: the image-clipped bounds of projected 3D boxes, and box ops in the manner of torchvision.ops.

Boxes are (N, 4) float64 pixels, `xyxy` = (x_min, y_min, x_max, y_max) unless named `xywh` (COCO).
"""

from __future__ import annotations

import numpy as np

from pointglip_data.geometry.clipping import clip_box_edges_near

Z_NEAR = 0.1  # metres: the near plane that box outlines are clipped at by default (mode "clip")
_PAIRS = np.array([(i, j) for i in range(20) for j in range(i + 1, 20)], dtype=np.int64)


def convex_bounds_in_image(
    points_uv: np.ndarray, valid: np.ndarray, width: float | np.ndarray, height: float | np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of (convex hull of each point set) intersected with the image [0, width] x [0, height].

    points_uv: (M, k, 2) float64 pixels; valid: (M, k) bool marks the points of each set; width, height: one
    image size, or one per set (M,). Returns boxes_xyxy
    (M, 4) and ok (M,) (False where the hull misses the image or there are no valid points). This is what the
    devkit's `post_process_coords` computes with shapely, done for all boxes at once, and it never fails on a
    degenerate hull (one or two points, or collinear ones), where shapely's hull has no exterior.

    Method: the intersection's extreme points are (a) hull points inside the image and (b) the ends of the
    hull's chord along each image border, clipped to that border. A hull's chord along a line is spanned by the
    crossings of all point-pair segments with it, so no hull needs to be built.
    """
    pts = np.asarray(points_uv, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    m, k = valid.shape
    inf = np.inf
    w = np.broadcast_to(np.asarray(width, dtype=np.float64), (m,))
    h = np.broadcast_to(np.asarray(height, dtype=np.float64), (m,))
    inside = valid & (pts[..., 0] >= 0) & (pts[..., 0] <= w[:, None]) & (pts[..., 1] >= 0) & (pts[..., 1] <= h[:, None])
    lo = np.where(inside[..., None], pts, inf).min(axis=1)  # (M, 2)
    hi = np.where(inside[..., None], pts, -inf).max(axis=1)
    pairs = _PAIRS[(_PAIRS[:, 0] < k) & (_PAIRS[:, 1] < k)]
    a, b = pts[:, pairs[:, 0]], pts[:, pairs[:, 1]]  # (M, P, 2)
    pv = valid[:, pairs[:, 0]] & valid[:, pairs[:, 1]]
    # single valid points also touch a border when they lie on it: treat each point as a zero-length segment
    a = np.concatenate([a, pts], axis=1)
    b = np.concatenate([b, pts], axis=1)
    pv = np.concatenate([pv, valid], axis=1)
    zero = np.zeros(m)
    for axis, value, span in ((0, zero, h), (0, w, h), (1, zero, w), (1, h, w)):
        other = 1 - axis
        da = a[..., axis] - value[:, None]
        db = b[..., axis] - value[:, None]
        crosses = pv & (da * db <= 0)
        denom = a[..., axis] - b[..., axis]
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.where(np.abs(denom) > 0, da / denom, 0.0)
        # a segment lying on the border contributes both of its ends
        on_line = crosses & (np.abs(denom) == 0)
        c1 = a[..., other] + s * (b[..., other] - a[..., other])
        c_lo = np.where(on_line, np.minimum(a[..., other], b[..., other]), c1)
        c_hi = np.where(on_line, np.maximum(a[..., other], b[..., other]), c1)
        t_min = np.where(crosses, c_lo, inf).min(axis=1)
        t_max = np.where(crosses, c_hi, -inf).max(axis=1)
        t_min, t_max = np.maximum(t_min, 0.0), np.minimum(t_max, span)
        has = t_max >= t_min
        for t in (t_min, t_max):
            cand = np.empty((m, 2))
            cand[:, axis] = value
            cand[:, other] = t
            lo = np.where(has[:, None], np.minimum(lo, cand), lo)
            hi = np.where(has[:, None], np.maximum(hi, cand), hi)
    ok = np.isfinite(lo).all(axis=1)
    boxes = np.concatenate([lo, hi], axis=1)
    boxes[~ok] = 0.0
    return boxes, ok


def project_box_outline(
    corners_cam: np.ndarray, intrinsic: np.ndarray, mode: str, z_near: float = Z_NEAR
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Projected outline points (M, k, 2), validity (M, k) and depth (M, k) of boxes with corners (M, 8, 3),
    camera frame; or, with one intrinsic per camera (C, 3, 3), of corners (C, M, 8, 3) -> (C, M, k, ...).

    mode "devkit": the corners with z > 0, projected (the nuScenes / mmdetection3d recipe; boxes that straddle
    the image plane come out shrunken or wrong). mode "clip": the box's edges clipped at the near plane z_near
    first, so the projection bounds the box's true image.
    """
    corners_cam = np.asarray(corners_cam, dtype=np.float64)
    lead = corners_cam.shape[:-2]
    flat: np.ndarray = corners_cam.reshape(-1, 8, 3)
    points: np.ndarray
    valid: np.ndarray
    if mode == "devkit":
        points, valid = flat, flat[..., 2] > 0
    elif mode == "clip":
        points, valid = clip_box_edges_near(flat, z_near)
    else:
        raise ValueError(f"unknown box mode {mode!r}")
    points = points.reshape(lead + points.shape[1:])
    valid = valid.reshape(lead + valid.shape[1:])
    K = np.asarray(intrinsic, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        if K.ndim == 2:
            uvw = points @ K.T
        else:  # one intrinsic per camera: (C, M, 8, 3) corners, the same product per camera
            uvw = np.stack([p @ Ki.T for p, Ki in zip(points, K)]) if len(K) else points.copy()
        uv = uvw[..., :2] / uvw[..., 2:3]
    valid = valid & np.isfinite(uv).all(axis=-1)
    return np.where(valid[..., None], uv, 0.0), valid, points[..., 2]


def xyxy_to_xywh(boxes_xyxy: np.ndarray) -> np.ndarray:
    b = np.asarray(boxes_xyxy, dtype=np.float64)
    return np.concatenate([b[..., :2], b[..., 2:] - b[..., :2]], axis=-1)


def xywh_to_xyxy(boxes_xywh: np.ndarray) -> np.ndarray:
    b = np.asarray(boxes_xywh, dtype=np.float64)
    return np.concatenate([b[..., :2], b[..., :2] + b[..., 2:]], axis=-1)


def box_area(boxes_xyxy: np.ndarray) -> np.ndarray:
    b = np.asarray(boxes_xyxy, dtype=np.float64)
    return np.clip(b[..., 2] - b[..., 0], 0, None) * np.clip(b[..., 3] - b[..., 1], 0, None)


def box_iou(a_xyxy: np.ndarray, b_xyxy: np.ndarray) -> np.ndarray:
    """Pairwise IoU (N, M) of boxes (N, 4) and (M, 4), xyxy."""
    a = np.asarray(a_xyxy, dtype=np.float64)[:, None, :]
    b = np.asarray(b_xyxy, dtype=np.float64)[None, :, :]
    iw = np.clip(np.minimum(a[..., 2], b[..., 2]) - np.maximum(a[..., 0], b[..., 0]), 0, None)
    ih = np.clip(np.minimum(a[..., 3], b[..., 3]) - np.maximum(a[..., 1], b[..., 1]), 0, None)
    inter = iw * ih
    union = box_area(a) + box_area(b) - inter
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(union > 0, inter / union, 0.0)
