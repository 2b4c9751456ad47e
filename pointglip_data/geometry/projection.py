"""Pinhole projection."""

from __future__ import annotations

import numpy as np

from pointglip_data.geometry.transforms import apply_matrix


def project_points(points_cam: np.ndarray, intrinsic: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project points (N, 3), camera frame (x right, y down, z forward), metres, with a 3x3 intrinsic.

    Returns `uv` (N, 2) float64 pixel coordinates (pixel centres at integer + 0.5 is *not* assumed: this is the
    devkit's `view_points(..., normalize=True)` convention) and `depth` (N,) float64, the camera-frame z.
    Points with z <= 0 get non-finite or meaningless uv; callers filter by depth first.
    """
    points_cam = np.asarray(points_cam, dtype=np.float64)
    K = np.asarray(intrinsic, dtype=np.float64)
    depth = points_cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        proj = apply_matrix(K, points_cam)
        uv = proj[:, :2] / proj[:, 2:3]
    return uv, depth
