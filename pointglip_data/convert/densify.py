"""Lidar points before projection: cleaning, deterministic capping, ring indices, cubic densification along rings.

All functions take and return (N, C) arrays in the keyframe's lidar frame (x, y, z in metres, then intensity and
ring, and optionally a sweep index); none of them loops over points in Python.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np

MIN_RANGE = 0.1  # metres: nuScenes stores rays without a return as points at (almost) the origin


def drop_invalid(points: np.ndarray) -> np.ndarray:
    """Remove no-return points (range < 0.1 m) and non-finite rows from (N, C) points."""
    from pointglip_data.convert.kernels import clean_points

    if points.ndim == 2 and points.shape[1] >= 3 and points.dtype == np.float64 and MIN_RANGE == 0.1:
        return clean_points(points)[0]  # one compiled pass instead of four numpy ones
    r = np.linalg.norm(points[:, :3], axis=1)
    return points[(r >= MIN_RANGE) & np.isfinite(points).all(axis=1)]


def cap_points(points: np.ndarray, max_points: int, seed: int, key: str) -> np.ndarray:
    """At most `max_points` rows, chosen without replacement by a generator seeded from (seed, key); order kept."""
    if len(points) <= max_points:
        return points
    rng = np.random.default_rng([seed, zlib.crc32(key.encode())])
    keep = np.sort(rng.choice(len(points), size=max_points, replace=False))
    return points[keep]


def rings_from_elevation(points_xyz: np.ndarray, num_rings: int) -> np.ndarray:
    """Ring index (N,) int64 from each point's elevation angle, for data without a usable ring column.

    The beams of a spinning lidar are evenly spaced in elevation between the data's 0.5th and 99.5th elevation
    percentiles; each point goes to the nearest beam.
    """
    xyz = np.asarray(points_xyz, dtype=np.float64)
    el = np.arctan2(xyz[:, 2], np.hypot(xyz[:, 0], xyz[:, 1]))
    if len(el) == 0 or num_rings == 1:
        return np.zeros(len(el), dtype=np.int64)
    lo, hi = np.percentile(el, [0.5, 99.5])
    step = (hi - lo) / (num_rings - 1) if hi > lo else 1.0
    return np.clip(np.round((el - lo) / step), 0, num_rings - 1).astype(np.int64)


def ring_column_usable(points: np.ndarray) -> bool:
    """Whether column 4 holds ring indices: whole numbers, not all equal."""
    if points.shape[1] < 5 or len(points) == 0:
        return False
    ring = points[:, 4]
    return bool(np.all(ring == np.round(ring)) and ring.min() >= 0 and ring.max() > ring.min())


def catmull_rom_weights(k: int) -> np.ndarray:
    """(k, 4) weights of p0..p3 for the k points at t = j / (k + 1), j = 1..k, of a uniform Catmull-Rom segment."""
    t = np.arange(1, k + 1, dtype=np.float64) / (k + 1)
    t2, t3 = t * t, t * t * t
    return 0.5 * np.stack([-t3 + 2 * t2 - t, 3 * t3 - 5 * t2 + 2, -3 * t3 + 4 * t2 + t, t3 - t2], axis=1)


def ring_pair_indices(points: np.ndarray, groups: np.ndarray, max_gap: float) -> tuple[np.ndarray, ...]:
    """Rows (i0, i1, i2, i3) of `points` controlling each Catmull-Rom segment that `densify_rings` would fill."""
    plan = ring_neighbours(points, groups, max_gap)
    return tuple(plan.order[p] for p in plan.pairs)


@dataclass(frozen=True, eq=False)
class RingPlan:
    """A keyframe's points in ring order (by group, then azimuth) and the gaps to densify, as the projection
    (`kernels.project_densify`) takes them."""

    order: np.ndarray  # (N,) int64: the row of the keyframe's points at each ring position
    positions: np.ndarray  # (N,) int64: the ring position of each row (order's inverse)
    points: np.ndarray  # (N, 3) float64 x, y, z in ring order, lidar frame, metres
    pairs: tuple[np.ndarray, ...]  # (i0, i1, i2, i3), (P,) int64 each: ring positions of each gap's control points
    point_box: np.ndarray  # `kernels.block_bounds` of blocks of consecutive points
    pair_box: np.ndarray  # `kernels.block_bounds` of blocks of consecutive pairs

    @classmethod
    def unsorted(cls, xyz: np.ndarray) -> RingPlan:
        """The points in their own order, with no gaps: what the projection takes when nothing is densified."""
        from pointglip_data.convert.kernels import block_bounds

        rows = np.arange(len(xyz))
        none = np.zeros(0, np.int64)
        return cls(rows, rows, xyz, (none, none, none, none), *block_bounds(xyz, rows, none, none, none, none))


def ring_neighbours(points: np.ndarray, groups: np.ndarray, max_gap: float) -> RingPlan:
    """The `RingPlan` of `points` (N, >= 3; x, y, z first) with ring groups (N,): the gaps `densify_rings`
    fills."""
    from pointglip_data.convert.kernels import ring_plan

    xyz = np.ascontiguousarray(points[:, :3], dtype=np.float64)
    az = np.arctan2(xyz[:, 1], xyz[:, 0])  # numpy's arctan2 (the compiled one may differ in the last bit)
    order, positions, ring_xyz, i0, i1, i2, i3, point_box, pair_box = ring_plan(
        xyz, np.ascontiguousarray(groups, dtype=np.int64), az, float(max_gap)
    )
    return RingPlan(order, positions, ring_xyz, (i0, i1, i2, i3), point_box, pair_box)


def densify_rings(points: np.ndarray, groups: np.ndarray, k: int, max_gap: float) -> np.ndarray:
    """Insert `k` points between azimuth-consecutive returns of each ring, on a Catmull-Rom curve.

    points: (N, C) float, columns x, y, z, intensity, ...; groups: (N,) int, one value per ring (and sweep).
    A pair is bridged only if its ranges differ by at most `max_gap` metres and its azimuth gap is at most 2.5
    times the ring's typical step (no bridging across missing returns); a neighbour across a range jump is
    replaced by the pair's own end point, so an object's curve never bends towards the background. Each ring is
    closed across +-pi. Inserted rows interpolate intensity linearly and copy the other columns from the pair's
    first point. Returns the original rows followed by the new ones.
    """
    if k == 0 or len(points) < 2:
        return points
    i0, i1, i2, i3 = ring_pair_indices(points, groups, max_gap)
    if len(i1) == 0:
        return points
    w = catmull_rom_weights(k)  # (k, 4)
    P = np.asarray(points[:, :3], dtype=np.float64)
    new_xyz = (
        w[None, :, 0, None] * P[i0][:, None] + w[None, :, 1, None] * P[i1][:, None]
        + w[None, :, 2, None] * P[i2][:, None] + w[None, :, 3, None] * P[i3][:, None]
    ).reshape(-1, 3)  # fmt: skip
    t = np.tile(np.arange(1, k + 1) / (k + 1), len(i1))
    s1, s2 = np.repeat(i1, k), np.repeat(i2, k)
    new = points[s1].astype(points.dtype)
    new[:, :3] = new_xyz
    new[:, 3] = (1 - t) * points[s1, 3] + t * points[s2, 3]
    return np.concatenate([points, new])
