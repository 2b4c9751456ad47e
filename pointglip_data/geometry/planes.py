"""Plane fitting by RANSAC over whole arrays: every candidate plane is scored at once (no loop over points).

A plane is (normal (3,), offset): points p with normal . p + offset = 0; the normal is unit length and, for the
ground-plane use here, points up (+z), so the signed distance is the height above the plane.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class PlaneFit:
    """A fitted plane and the rows of the input that support it."""

    normal: np.ndarray  # (3,) float64, unit, normal[2] >= 0
    offset: float
    inliers: np.ndarray  # (N,) bool, |distance| <= threshold
    num_inliers: int


def plane_distance(points: np.ndarray, normal: np.ndarray, offset: float) -> np.ndarray:
    """Signed distance (N,) of points (N, 3) to the plane (positive on the normal's side), same units."""
    p = np.asarray(points, dtype=np.float64)
    n = np.asarray(normal, dtype=np.float64)
    return p[:, 0] * n[0] + p[:, 1] * n[1] + p[:, 2] * n[2] + offset


def plane_height_at(points_xy: np.ndarray, normal: np.ndarray, offset: float) -> np.ndarray:
    """z (N,) of the plane above points (N, 2) in its frame; the plane must not be vertical (normal[2] != 0)."""
    xy = np.asarray(points_xy, dtype=np.float64)
    n = np.asarray(normal, dtype=np.float64)
    return -(n[0] * xy[:, 0] + n[1] * xy[:, 1] + offset) / n[2]


def fit_plane_lstsq(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Total-least-squares plane through points (N>=3, 3): normal (3,) with normal[2] >= 0, offset."""
    p = np.asarray(points, dtype=np.float64)
    centroid = p.mean(axis=0)
    _, _, vt = np.linalg.svd(p - centroid, full_matrices=False)
    n = vt[-1]
    if n[2] < 0:
        n = -n
    return n, float(-n @ centroid)


def fit_plane_ransac(
    points: np.ndarray,
    rng: np.random.Generator,
    *,
    threshold: float = 0.2,
    iterations: int = 128,
    max_tilt_deg: float = 15.0,
    candidates: np.ndarray | None = None,
    score_points: int = 4096,
) -> PlaneFit | None:
    """The near-horizontal plane with the most points within `threshold` of it, refined by least squares.

    points: (N, 3) float64, a frame whose +z is up (e.g. the ego frame), metres. Triples are drawn from the rows
    `candidates` (bool (N,) or indices; default all) and kept only if their normal is within `max_tilt_deg` of +z;
    all `iterations` candidates are scored together on a random subset of `score_points` rows. The winner is refit
    to its inliers (total least squares) and its inliers recounted on every row. None when no candidate is valid
    (fewer than 3 points, or all triples degenerate or too tilted).
    """
    p = np.asarray(points, dtype=np.float64)
    rows = np.arange(len(p)) if candidates is None else np.asarray(candidates)
    if rows.dtype == bool:
        rows = np.flatnonzero(rows)
    if len(rows) < 3:
        return None
    tri = p[rows[rng.integers(0, len(rows), size=(iterations, 3))]]  # (I, 3, 3)
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(normals, axis=1)
    ok = norm > 1e-9
    normals = normals[ok] / norm[ok, None]
    normals *= np.where(normals[:, 2] < 0, -1.0, 1.0)[:, None]
    tri = tri[ok]
    level = normals[:, 2] >= np.cos(np.radians(max_tilt_deg))
    normals, tri = normals[level], tri[level]
    if len(normals) == 0:
        return None
    offsets = -np.einsum("ij,ij->i", normals, tri[:, 0])
    sub = p if len(p) <= score_points else p[rng.choice(len(p), size=score_points, replace=False)]
    scores = (np.abs(sub @ normals.T + offsets) <= threshold).sum(axis=0)  # (I,)
    best = int(np.argmax(scores))
    n, d = normals[best], float(offsets[best])
    inliers = np.abs(plane_distance(p, n, d)) <= threshold
    if inliers.sum() >= 3:
        n2, d2 = fit_plane_lstsq(p[inliers])
        if n2[2] >= np.cos(np.radians(max_tilt_deg)):
            n, d = n2, d2
            inliers = np.abs(plane_distance(p, n, d)) <= threshold
    return PlaneFit(n, d, inliers, int(inliers.sum()))
