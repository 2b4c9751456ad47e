"""Oriented rectangles fitted to 2D point sets (bird's-eye footprints), batched over groups of points.

Search-based rectangle fitting (Zhang et al., "Efficient L-shape fitting for vehicle detection using laser
scanners", IV 2017): for every orientation theta in [0, pi/2) at `step_deg`, the points' extents along
e1 = (cos theta, sin theta) and e2 = (-sin theta, cos theta) define a rectangle, and a criterion picks theta:
- "area": the smallest rectangle. Its exact optimum has a side on the convex hull (what rotating calipers
  enumerate); the search finds it to within step / 2.
- "closeness": the largest sum of 1 / max(distance to the nearest rectangle side, d0). A lidar sees an object's
  near faces only, an L or an I; closeness puts those faces on the rectangle's sides, where the smallest rectangle
  would cut diagonally across an L's open side.
All groups and orientations are evaluated together: (P, K) arrays and segment reductions, no per-group loop.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pointglip_data.geometry.segments import group_order

CRITERIA = ("area", "closeness")


@dataclass(frozen=True, eq=False)
class Rectangles:
    """G rectangles: side 1 along (cos angle, sin angle) with length extent[:, 0], side 2 perpendicular."""

    center: np.ndarray  # (G, 2) float64, frame of the input points
    extent: np.ndarray  # (G, 2) float64, side lengths along e1 and e2 (>= 0)
    angle: np.ndarray  # (G,) float64 radians in [0, pi/2): direction of side 1


def fit_rectangles(
    points_xy: np.ndarray,
    groups: np.ndarray,
    num_groups: int,
    *,
    criterion: str = "closeness",
    step_deg: float = 1.0,
    coarse_step_deg: float | None = 5.0,
    d0: float = 0.01,
) -> Rectangles:
    """One rectangle per group of points (N, 2) (groups (N,) in [0, G)); empty groups get NaN rectangles.

    With `coarse_step_deg`, orientations are searched at that step first, then at `step_deg` within one coarse
    step of each group's best (far fewer orientations; a criterion with two optima more than a coarse step apart
    can end in the lesser one). None searches every `step_deg` orientation.
    """
    if criterion not in CRITERIA:
        raise ValueError(f"unknown criterion {criterion!r} (known: {', '.join(CRITERIA)})")
    xy = np.asarray(points_xy, dtype=np.float64)
    order, starts, counts = group_order(groups, num_groups)
    center = np.full((num_groups, 2), np.nan)
    extent = np.full((num_groups, 2), np.nan)
    angle = np.full(num_groups, np.nan)
    ok = counts > 0
    if not ok.any():
        return Rectangles(center, extent, angle)
    xy = xy[order]
    g = np.asarray(groups, dtype=np.int64)[order]
    # centre each group first: keeps the projections small, so the closeness distances lose no precision
    s = starts[ok]
    mean = np.zeros((num_groups, 2))
    mean[ok] = np.add.reduceat(xy, s, axis=0) / counts[ok, None]
    local = xy - mean[g]
    row = (np.cumsum(ok) - 1)[g]  # each point's row among the non-empty groups
    n_ok = int(ok.sum())
    deg = np.pi / 180.0
    if coarse_step_deg is None or coarse_step_deg <= step_deg:
        theta = np.broadcast_to(np.arange(0.0, 90.0, step_deg) * deg, (n_ok, int(np.ceil(90.0 / step_deg))))
    else:
        coarse = np.broadcast_to(
            np.arange(0.0, 90.0, coarse_step_deg) * deg, (n_ok, int(np.ceil(90 / coarse_step_deg)))
        )
        best, *_ = _search(local, row, s, coarse, criterion, d0)
        fine = np.arange(-coarse_step_deg, coarse_step_deg + 1e-9, step_deg) * deg
        theta = np.mod(coarse[np.arange(n_ok), best][:, None] + fine[None, :], np.pi / 2)
    best, lo1, hi1, lo2, hi2 = _search(local, row, s, theta, criterion, d0)
    k = np.arange(n_ok)
    a = theta[k, best]
    m1 = 0.5 * (lo1[k, best] + hi1[k, best])
    m2 = 0.5 * (lo2[k, best] + hi2[k, best])
    ca, sa = np.cos(a), np.sin(a)
    center[ok] = mean[ok] + np.column_stack([m1 * ca - m2 * sa, m1 * sa + m2 * ca])
    extent[ok] = np.column_stack([hi1[k, best] - lo1[k, best], hi2[k, best] - lo2[k, best]])
    angle[ok] = a
    return Rectangles(center, extent, angle)


def _search(local, row, starts, theta, criterion, d0):
    """Best orientation index per group among theta (G, K) (each group its own K angles), and the extents."""
    c, sn = np.cos(theta)[row], np.sin(theta)[row]  # (P, K)
    p1 = local[:, :1] * c + local[:, 1:] * sn
    p2 = -local[:, :1] * sn + local[:, 1:] * c
    lo1, hi1 = np.minimum.reduceat(p1, starts, axis=0), np.maximum.reduceat(p1, starts, axis=0)  # (G, K)
    lo2, hi2 = np.minimum.reduceat(p2, starts, axis=0), np.maximum.reduceat(p2, starts, axis=0)
    if criterion == "area":
        best = np.argmin((hi1 - lo1) * (hi2 - lo2), axis=1)
    else:
        d1 = np.minimum(hi1[row] - p1, p1 - lo1[row])
        d2 = np.minimum(hi2[row] - p2, p2 - lo2[row])
        beta = np.add.reduceat(1.0 / np.maximum(np.minimum(d1, d2), d0), starts, axis=0)
        best = np.argmax(beta, axis=1)
    return best, lo1, hi1, lo2, hi2


def rectangle_corners(center: np.ndarray, extent: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Corners (G, 4, 2) of rectangles, counter-clockwise from (+e1, +e2)."""
    center = np.asarray(center, dtype=np.float64).reshape(-1, 2)
    half = 0.5 * np.asarray(extent, dtype=np.float64).reshape(-1, 2)
    a = np.asarray(angle, dtype=np.float64).reshape(-1)
    e1 = np.stack([np.cos(a), np.sin(a)], axis=-1)
    e2 = np.stack([-np.sin(a), np.cos(a)], axis=-1)
    signs = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], dtype=np.float64)
    return (
        center[:, None, :]
        + (signs[None, :, 0:1] * half[:, None, 0:1]) * e1[:, None, :]
        + (signs[None, :, 1:2] * half[:, None, 1:2]) * e2[:, None, :]
    )
