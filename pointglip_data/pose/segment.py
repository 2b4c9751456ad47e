"""Segmentation of the object in an RGB-D frame: back-project the pixels inside a 2D box, voxel filter, remove the
supporting plane (RANSAC on a ring of pixels around the box), keep one Euclidean cluster (DBSCAN), and compute
normals and curvature.

Box convention: [x1, y1, x2, y2] in pixels; pixel column u is inside when floor(x1) <= u < ceil(x2) (rows alike),
the COCO convention where pixel u covers [u, u + 1).
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable

import numpy as np

from pointglip_data.errors import PointglipWarning, PoseInputError, require
from pointglip_data.pose.config import SegmentSettings
from pointglip_data.pose.features import voxel_filter
from pointglip_data.pose.records import RGBDFrame, Segment


def box_to_pixels(box_xyxy: np.ndarray, width: int, height: int, where: str = "box") -> tuple[int, int, int, int]:
    """Integer pixel bounds (u0, v0, u1, v1), u0 <= u < u1, of a box clipped to the image.

    A box that does not overlap the image, or has no area, raises PoseInputError naming `where`; one that sticks
    out is clipped with a warning.
    """
    box = np.asarray(box_xyxy, dtype=np.float64).reshape(-1)
    if box.shape != (4,) or not np.all(np.isfinite(box)):
        raise PoseInputError(f"{where}: a box must be 4 finite numbers [x1, y1, x2, y2]")
    x1, y1, x2, y2 = box
    if x2 <= x1 or y2 <= y1:
        raise PoseInputError(f"{where}: box [{x1:g}, {y1:g}, {x2:g}, {y2:g}] has no area (need x2 > x1 and y2 > y1)")
    u0, v0, u1, v1 = int(np.floor(x1)), int(np.floor(y1)), int(np.ceil(x2)), int(np.ceil(y2))
    if u1 <= 0 or v1 <= 0 or u0 >= width or v0 >= height:
        raise PoseInputError(f"{where}: box [{x1:g}, {y1:g}, {x2:g}, {y2:g}] lies outside the {width}x{height} image")
    clipped = (max(u0, 0), max(v0, 0), min(u1, width), min(v1, height))
    if clipped != (u0, v0, u1, v1):
        warnings.warn(
            f"{where}: box [{x1:g}, {y1:g}, {x2:g}, {y2:g}] clipped to the {width}x{height} image",
            PointglipWarning,
            stacklevel=2,
        )
    return clipped


def backproject_box(
    frame: RGBDFrame,
    pixels: tuple[int, int, int, int],
    min_depth_m: float = 0.0,
    max_depth_m: float = np.inf,
    step: int = 1,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Lift the valid depth pixels inside `pixels` (u0, v0, u1, v1), every `step`-th row and column, to the
    camera frame.

    Returns points_cam (N, 3) float64 metres, colors (N, 3) float64 RGB in [0, 1] and uv (N, 2) int64 pixels.
    """
    u0, v0, u1, v1 = pixels
    z = frame.depth_m[v0:v1:step, u0:u1:step].astype(np.float64)
    ok = np.isfinite(z) & (z > min_depth_m) & (z < max_depth_m)
    vs, us = np.nonzero(ok)
    z = z[vs, us]
    us = us * step + u0
    vs = vs * step + v0
    K = frame.intrinsic
    # Invert K exactly for a pinhole with skew: y from the second row, then x from the first.
    y = (vs - K[1, 2]) / K[1, 1]
    x = (us - K[0, 2] - K[0, 1] * y) / K[0, 0]
    points = np.column_stack([x * z, y * z, z])
    colors = frame.color[vs, us].astype(np.float64) / 255.0
    return points, colors, np.column_stack([us, vs])


def fit_plane_ransac(
    points: np.ndarray, threshold_m: float, iterations: int, rng: np.random.Generator
) -> tuple[np.ndarray, float, np.ndarray]:
    """The plane n.x + d = 0 with the most inliers (|distance| < threshold) among `iterations` random triples.

    Vectorised over hypotheses; the winner is refit to its inliers by least squares. Returns the unit normal (3,)
    facing the camera at the origin, d, and the inlier mask (N,).
    """
    n = len(points)
    if n < 3:
        return np.array([0.0, 0.0, -1.0]), 0.0, np.zeros(n, dtype=bool)
    triples = rng.integers(0, n, size=(iterations, 3))
    a, b, c = (points[triples[:, i]] for i in range(3))
    normals = np.cross(b - a, c - a)
    norm = np.linalg.norm(normals, axis=1)
    good = norm > 1e-12
    if not good.any():
        return np.array([0.0, 0.0, -1.0]), 0.0, np.zeros(n, dtype=bool)
    normals = normals[good] / norm[good, None]
    ds = -np.einsum("hd,hd->h", normals, a[good])
    counts = np.sum(np.abs(points @ normals.T + ds) < threshold_m, axis=0)  # (hypotheses,)
    best = int(np.argmax(counts))
    inliers = np.abs(points @ normals[best] + ds[best]) < threshold_m
    centre = points[inliers].mean(axis=0)
    _, _, vt = np.linalg.svd(points[inliers] - centre, full_matrices=False)
    normal = vt[-1]
    if np.dot(normal, -centre) < 0:  # face the camera
        normal = -normal
    return normal, -float(np.dot(normal, centre)), np.abs(points @ normal - np.dot(normal, centre)) < threshold_m


def surrounding_points(frame: RGBDFrame, pixels: tuple[int, int, int, int], settings: SegmentSettings) -> np.ndarray:
    """Camera-frame points (M, 3) of a ring around the box (15 % of its size, at least 8 px; every other pixel):
    mostly the surface the object stands on, whatever the box holds."""
    u0, v0, u1, v1 = pixels
    margin = max(8, int(0.15 * max(u1 - u0, v1 - v0)))
    outer = (max(u0 - margin, 0), max(v0 - margin, 0), min(u1 + margin, frame.width), min(v1 + margin, frame.height))
    points, _, uv = backproject_box(frame, outer, settings.min_depth_m, settings.max_depth_m, step=2)
    inside = (uv[:, 0] >= u0) & (uv[:, 0] < u1) & (uv[:, 1] >= v0) & (uv[:, 1] < v1)
    return points[~inside]


def dbscan_labels(points: np.ndarray, eps_m: float, min_points: int) -> np.ndarray:
    """Cluster labels (N,) int64 by DBSCAN (Open3D); -1 marks noise."""
    o3d = require("open3d", "pose")
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    return np.asarray(cloud.cluster_dbscan(eps=eps_m, min_points=min_points, print_progress=False), dtype=np.int64)


def choose_cluster(
    labels: np.ndarray,
    uv: np.ndarray,
    pixels: tuple[int, int, int, int],
    mode: str,
    color_match: np.ndarray | None = None,
) -> int:
    """The label of the object's cluster, -1 when there is none.

    "iou": the cluster whose pixel extent best overlaps the box (an occluder or a neighbour is cut by the box, the
    object fills it); "largest": the most points; "centre": most points in the central half of the box. With
    `color_match` (N,) in [0, 1] (how well each point's colour fits the object's), each cluster's key is weighted
    by its mean match, so a grey occluder filling the box loses to the coloured object. Ties go to the larger
    cluster.
    """
    valid = labels >= 0
    if not valid.any():
        return -1
    n_labels = int(labels.max()) + 1
    sizes = np.bincount(labels[valid], minlength=n_labels)
    u0, v0, u1, v1 = pixels
    if mode == "largest":
        key = sizes.astype(np.float64)
    elif mode == "centre":
        cu, cv = (u0 + u1) / 2, (v0 + v1) / 2
        central = valid & (np.abs(uv[:, 0] - cu) <= (u1 - u0) / 4) & (np.abs(uv[:, 1] - cv) <= (v1 - v0) / 4)
        key = np.bincount(labels[central], minlength=n_labels).astype(np.float64)
    else:
        lab = labels[valid]
        lo = np.full((n_labels, 2), np.inf)
        hi = np.full((n_labels, 2), -np.inf)
        np.minimum.at(lo, lab, uv[valid])
        np.maximum.at(hi, lab, uv[valid])
        inter = np.prod(np.clip(hi - lo, 0, None), axis=1)  # the cluster's extent lies inside the box
        key = inter / float((u1 - u0) * (v1 - v0))
    if color_match is not None:
        match = np.bincount(labels[valid], weights=color_match[valid], minlength=n_labels) / np.maximum(sizes, 1)
        key = key * match
    return int(np.lexsort((sizes, key))[-1])


def segment_object(
    frame: RGBDFrame,
    box_xyxy: np.ndarray | None,
    settings: SegmentSettings,
    rng: np.random.Generator,
    where: str = "box",
    color_match: Callable[[np.ndarray], np.ndarray] | None = None,
) -> Segment:
    """The object's points inside `box_xyxy` (None: the whole image, no cluster choice: every cluster is kept).

    color_match: maps RGB colours (N, 3) in [0, 1] to how well they fit the object (N,) in [0, 1]
    (`PoseFilter.color_match`); it weights the cluster choice.

    Raises PoseInputError naming `where` when the box has no valid depth or nothing is left after filtering.
    """
    t0 = time.perf_counter()
    if box_xyxy is None:
        pixels = (0, 0, frame.width, frame.height)
    else:
        pixels = box_to_pixels(box_xyxy, frame.width, frame.height, where)
    points, colors, uv = backproject_box(frame, pixels, settings.min_depth_m, settings.max_depth_m)
    stats: dict = {"pixels_with_depth": int(len(points))}
    if len(points) == 0:
        raise PoseInputError(f"{where}: no valid depth inside box {list(pixels)} (pixels u0, v0, u1, v1)")
    points, colors, uv_mean = voxel_filter(points, settings.voxel_size, colors, uv)
    stats["voxels"] = int(len(points))
    keep = np.ones(len(points), dtype=bool)
    if settings.remove_plane and len(points) >= 3 * settings.min_points:
        support_points = surrounding_points(frame, pixels, settings)
        if len(support_points) < 3 * settings.min_points:
            # The box covers (nearly) the whole image: what surrounds the object is its own border ring.
            u0, v0, u1, v1 = pixels
            ring = max(3.0, 0.08 * min(u1 - u0, v1 - v0))
            border = (
                (uv_mean[:, 0] < u0 + ring)
                | (uv_mean[:, 0] >= u1 - ring)
                | (uv_mean[:, 1] < v0 + ring)
                | (uv_mean[:, 1] >= v1 - ring)
            )
            support_points = points[border]
        support = False
        if len(support_points) >= 3:
            normal, d, ring_inliers = fit_plane_ransac(
                support_points, settings.plane_threshold_m, settings.plane_iterations, rng
            )
            inliers = np.abs(points @ normal + d) < settings.plane_threshold_m
            support = ring_inliers.mean() >= settings.plane_support_fraction and (~inliers).sum() >= settings.min_points
            if support:
                keep &= ~inliers
        stats["plane_removed"] = bool(support)
        stats["plane_points"] = int((~keep).sum())
    pts, cols, uv_kept = points[keep], colors[keep], uv_mean[keep]
    labels = (
        dbscan_labels(pts, settings.dbscan_eps_m, settings.dbscan_min_points) if len(pts) else np.zeros(0, np.int64)
    )
    stats["clusters"] = int(labels.max()) + 1 if len(labels) else 0
    if box_xyxy is None:
        chosen = labels >= 0
    else:
        match = color_match(cols) if color_match is not None else None
        label = choose_cluster(labels, uv_kept, pixels, settings.cluster, match)
        chosen = labels == label
    pts, cols = pts[chosen], cols[chosen]
    stats["points"] = int(len(pts))
    if len(pts) < settings.min_points:
        raise PoseInputError(
            f"{where}: only {len(pts)} object points left inside box {list(pixels)} after plane removal and "
            f"clustering (need {settings.min_points}); is the box on the object and the depth valid?"
        )
    stats["time_ms"] = 1000 * (time.perf_counter() - t0)
    u0, v0, u1, v1 = pixels
    # Normals and curvature are left to the Segment: computed for the points that are used, when they are used.
    return Segment(
        pts,
        cols,
        np.asarray(pixels, dtype=np.float64),
        stats,
        frame.depth_m[v0:v1, u0:u1],
        frame.intrinsic,
        settings.feature_radius,
    )
