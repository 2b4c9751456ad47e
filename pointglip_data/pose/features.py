"""Point-cloud features shared by the template and the segment: voxel filter, normals and curvature, farthest point
sampling, HSV colour. Pure functions on arrays (points in metres, colours RGB in [0, 1]).
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.spatial import cKDTree

from pointglip_data.pose.kernels import voxel_groups


def voxel_filter(points: np.ndarray, voxel_size: float, *extra: np.ndarray) -> tuple[np.ndarray, ...]:
    """Average points (N, 3) and any per-point arrays (N, ...) within cubic voxels of `voxel_size` metres.

    Returns the averaged points (M, 3) followed by the averaged extras, in the order of first occurrence of each
    voxel (deterministic). Like PCL's VoxelGrid filter: one centroid per occupied voxel.
    """
    points = np.asarray(points, dtype=np.float64)
    if len(points) == 0 or voxel_size <= 0:
        return (points, *extra)
    cells = np.floor(points / voxel_size).astype(np.int64)
    cells -= cells.min(axis=0)
    dims = cells.max(axis=0) + 1
    keys = (cells[:, 0] * dims[1] + cells[:, 1]) * dims[2] + cells[:, 2]  # exact 1-D key: 1-D unique is fast
    # Voxels numbered by first occurrence through a hash table (np.unique's sort cost more than the rest).
    inverse, m = voxel_groups(keys)
    counts = np.bincount(inverse, minlength=m).astype(np.float64)
    out = []
    for arr in (points, *extra):
        arr = np.asarray(arr, dtype=np.float64)
        flat = arr.reshape(len(arr), -1)
        sums = np.stack([np.bincount(inverse, weights=flat[:, j], minlength=m) for j in range(flat.shape[1])], 1)
        out.append((sums / counts[:, None]).reshape((m,) + arr.shape[1:]))
    return tuple(out)


def normals_and_curvature(
    points: np.ndarray,
    radius: float,
    max_neighbors: int = 24,
    viewpoint: np.ndarray | None = None,
    *,
    query: np.ndarray | None = None,
    tree: cKDTree | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Normals (M, 3) and curvature (M,) from the covariance of each point's neighbours within `radius` metres.

    Curvature is the surface variation l0 / (l0 + l1 + l2) of the covariance eigenvalues l0 <= l1 <= l2 (0 on a
    plane, at most 1/3). Up to `max_neighbors` nearest neighbours inside the radius are used, so both the template
    and a segment, filtered with the same voxel size, see the same scale. Normals point towards `viewpoint` when
    given (a camera at the origin of the points' frame: `np.zeros(3)`); points with fewer than 3 neighbours get a
    zero normal and curvature 0. `query` (M,) indices: only those points' features (neighbours among all points;
    default all, M = N); `tree`: a cKDTree of `points` already built.
    """
    points = np.asarray(points, dtype=np.float64)
    if len(points) == 0:
        return np.zeros((0, 3)), np.zeros(0)
    centres = points if query is None else points[np.asarray(query, dtype=np.int64)]
    n = len(centres)
    if n == 0:
        return np.zeros((0, 3)), np.zeros(0)
    k = min(max_neighbors, len(points))
    tree = cKDTree(points) if tree is None else tree
    dist, idx = tree.query(centres, k=k, distance_upper_bound=radius)
    valid = np.isfinite(dist.reshape(n, k))
    w = valid.astype(np.float64)
    count = w.sum(axis=1)
    # Offsets from the query point (which is its own first neighbour): the covariance is E[dd^T] - E[d]E[d]^T.
    d = (points[np.where(valid, idx.reshape(n, k), 0)] - centres[:, None, :]) * w[..., None]  # (M, k, 3)
    inv = 1.0 / np.maximum(count, 1)
    first = d.sum(axis=1) * inv[:, None]
    cov = np.matmul(d.transpose(0, 2, 1), d) * inv[:, None, None] - first[:, :, None] * first[:, None, :]
    evals, evecs = np.linalg.eigh(cov)  # ascending eigenvalues
    evals = np.maximum(evals, 0.0)
    total = evals.sum(axis=1)
    ok = (count >= 3) & (total > 0)
    curvature = np.where(ok, evals[:, 0] / np.where(ok, total, 1.0), 0.0)
    normals = np.where(ok[:, None], evecs[:, :, 0], 0.0)
    if viewpoint is not None:
        flip = np.einsum("nd,nd->n", normals, np.asarray(viewpoint, dtype=np.float64) - centres) < 0
        normals[flip] *= -1
    return normals, curvature


def farthest_point_sampling(points: np.ndarray, k: int, rng: np.random.Generator | None = None) -> np.ndarray:
    """Indices (k,) of `k` points (N, 3) chosen by farthest point sampling (PointNet++'s sampling step).

    Starts from a random point (from `rng`) or from point 0; each step adds the point farthest from those chosen.
    Vectorised over points, one step per chosen point.
    """
    points = np.asarray(points, dtype=np.float64)
    n = len(points)
    if k > n:
        raise ValueError(f"cannot pick {k} keypoints from {n} points")
    chosen = np.empty(k, dtype=np.int64)
    chosen[0] = 0 if rng is None else int(rng.integers(n))
    nearest = np.sum((points - points[chosen[0]]) ** 2, axis=1)
    for i in range(1, k):
        chosen[i] = int(np.argmax(nearest))
        np.minimum(nearest, np.sum((points - points[chosen[i]]) ** 2, axis=1), out=nearest)
    return chosen


def rgb_to_hsv(colors: np.ndarray) -> np.ndarray:
    """HSV (N, 3) float32 with hue, saturation and value all in [0, 1] from RGB colours (N, 3) in [0, 1]."""
    rgb = np.clip(np.asarray(colors, dtype=np.float32), 0.0, 1.0).reshape(-1, 1, 3)
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV).reshape(-1, 3)  # float input: H in degrees [0, 360)
    hsv[:, 0] /= 360.0
    return hsv


def hsv_coherence(
    hsv_a: np.ndarray,
    hsv_b: np.ndarray,
    sigma: float,
    hue_weight: float = 1.0,
    saturation_weight: float = 0.5,
    value_weight: float = 0.1,
) -> np.ndarray:
    """PCL HSVColorCoherence-style 1 / (1 + (w_h dh^2 + w_s ds^2 + w_v dv^2) / sigma^2) of HSV colours (..., 3)
    (broadcast), hue difference on the circle; float32."""
    dh = np.abs(hsv_a[..., 0] - hsv_b[..., 0])
    dh = np.minimum(dh, 1.0 - dh)
    ds = hsv_a[..., 1] - hsv_b[..., 1]
    dv = hsv_a[..., 2] - hsv_b[..., 2]
    diff2 = hue_weight * dh * dh + saturation_weight * ds * ds + value_weight * dv * dv
    return (1.0 / (1.0 + diff2 / np.float32(sigma**2))).astype(np.float32)
