"""Near-plane clipping for projecting geometry that straddles a camera's image plane."""

from __future__ import annotations

import numpy as np

# The 12 edges of a box as corner index pairs, in the devkit's corner order (see boxes3d.box_corners).
BOX_EDGES = np.array(
    [[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4], [0, 4], [1, 5], [2, 6], [3, 7]], dtype=np.int64
)


def clip_box_edges_near(corners_cam: np.ndarray, z_near: float) -> tuple[np.ndarray, np.ndarray]:
    """Points of each box's surface outline that lie at or beyond the near plane z = z_near.

    corners_cam: (M, 8, 3) float64, camera frame. Returns points (M, 20, 3) (8 corners then one crossing point per
    edge) and a mask (M, 20) of which are valid: corners with z >= z_near, and the near-plane crossing of every edge
    whose ends lie on opposite sides. Their projection bounds the box's image exactly (a convex body's image is the
    hull of its clipped outline).
    """
    corners_cam = np.asarray(corners_cam, dtype=np.float64)
    a = corners_cam[:, BOX_EDGES[:, 0]]  # (M, 12, 3)
    b = corners_cam[:, BOX_EDGES[:, 1]]
    za, zb = a[..., 2], b[..., 2]
    crosses = (za - z_near) * (zb - z_near) < 0
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(crosses, (z_near - za) / (zb - za), 0.0)
    crossing = a + s[..., None] * (b - a)
    crossing[..., 2] = np.where(crosses, z_near, crossing[..., 2])
    points = np.concatenate([corners_cam, crossing], axis=1)
    valid = np.concatenate([corners_cam[..., 2] >= z_near, crosses], axis=1)
    return points, valid


def clip_polygon_near(polygon_cam: np.ndarray, z_near: float) -> np.ndarray:
    """Sutherland-Hodgman clip of one planar polygon (K, 3), camera frame, to z >= z_near; returns (K', 3)."""
    poly = np.asarray(polygon_cam, dtype=np.float64)
    if len(poly) == 0:
        return poly
    inside = poly[:, 2] >= z_near
    if inside.all():
        return poly
    if not inside.any():
        return poly[:0]
    out = []
    n = len(poly)
    for i in range(n):
        cur, nxt = poly[i], poly[(i + 1) % n]
        cin, nin = inside[i], inside[(i + 1) % n]
        if cin:
            out.append(cur)
        if cin != nin:
            s = (z_near - cur[2]) / (nxt[2] - cur[2])
            p = cur + s * (nxt - cur)
            p[2] = z_near
            out.append(p)
    return np.array(out)
