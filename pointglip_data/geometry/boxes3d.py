"""Oriented 3D boxes given as centre (M, 3), size (M, 3) as nuScenes' (width, length, height) and rotation (M, 4)."""

from __future__ import annotations

import numpy as np

from pointglip_data.geometry.transforms import apply_matrix, apply_transform, matrix_to_quaternion, quaternion_to_matrix

# Corner order of the nuScenes devkit's Box.corners(): the first four face forward (+x), the last four backward.
CORNER_SIGNS = np.array(
    [
        [1, 1, 1, 1, -1, -1, -1, -1],  # x: length / 2
        [1, -1, -1, 1, 1, -1, -1, 1],  # y: width / 2
        [1, 1, -1, -1, 1, 1, -1, -1],  # z: height / 2
    ],
    dtype=np.float64,
).T  # (8, 3)


def box_corners(center: np.ndarray, size_wlh: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """Corners (M, 8, 3) of boxes, in the frame of `center`, ordered as the devkit's `Box.corners()`."""
    center = np.asarray(center, dtype=np.float64).reshape(-1, 3)
    size = np.asarray(size_wlh, dtype=np.float64).reshape(-1, 3)
    half_lwh = 0.5 * size[:, [1, 0, 2]]
    local = CORNER_SIGNS[None, :, :] * half_lwh[:, None, :]  # (M, 8, 3)
    rot = quaternion_to_matrix(np.asarray(rotation, dtype=np.float64).reshape(-1, 4))
    return np.einsum("mij,mkj->mki", rot, local) + center[:, None, :]


def transform_boxes(
    T_dst_from_src: np.ndarray, center_src: np.ndarray, rotation_src: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Boxes moved into another frame: `center_src` (M, 3) and `rotation_src` (M, 4) (w, x, y, z) in frame src, by
    the 4x4 rigid `T_dst_from_src` -> (centre (M, 3), rotation (M, 4)) in frame dst. Sizes do not change.

    What the devkit's `Box.translate` / `Box.rotate` chain does per box, for all boxes at once; M = 0 is fine.
    """
    T = np.asarray(T_dst_from_src, dtype=np.float64)
    center = np.asarray(center_src, dtype=np.float64).reshape(-1, 3)
    rotation = np.asarray(rotation_src, dtype=np.float64).reshape(-1, 4)
    if len(center) == 0:
        return np.zeros((0, 3)), np.zeros((0, 4))
    return apply_transform(T, center), matrix_to_quaternion(T[:3, :3][None] @ quaternion_to_matrix(rotation))


def points_in_boxes(points: np.ndarray, center: np.ndarray, size_wlh: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """Boolean mask (M, N): which points (N, 3) lie inside (or on) each box, with the devkit's corner-vector test.

    The devkit's `points_in_box` projects p - corner0 on the three box edges from corner 0; doing the same here
    keeps counts identical on boundary points, which a box-frame test would not guarantee. Only points within each
    box's bounding sphere along x (found by binary search over the x-sorted points) are tested.
    """
    points = np.asarray(points, dtype=np.float64)
    corners = box_corners(center, size_wlh, rotation)  # (M, 8, 3)
    m, n = corners.shape[0], points.shape[0]
    out = np.zeros((m, n), dtype=bool)
    if m == 0 or n == 0:
        return out
    p1 = corners[:, 0]
    axes = np.stack([corners[:, 4] - p1, corners[:, 1] - p1, corners[:, 3] - p1], axis=1)  # (M, 3 edges, 3)
    sq = np.einsum("mij,mij->mi", axes, axes)  # (M, 3)
    radius = 0.5 * np.linalg.norm(np.asarray(size_wlh, dtype=np.float64).reshape(-1, 3), axis=1) + 1e-6
    mid = corners.mean(axis=1)
    order = np.argsort(points[:, 0], kind="stable")
    xs = points[order, 0]
    lo = np.searchsorted(xs, mid[:, 0] - radius, side="left")
    hi = np.searchsorted(xs, mid[:, 0] + radius, side="right")
    for b in range(m):
        if hi[b] <= lo[b]:
            continue
        idx = order[lo[b] : hi[b]]
        proj = apply_matrix(axes[b], points[idx] - p1[b])  # (k, 3) edge projections
        out[b, idx] = np.all((proj >= 0) & (proj <= sq[b]), axis=1)
    return out
