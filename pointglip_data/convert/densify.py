"""Lidar points before projection: cleaning, deterministic capping, ring indices, cubic densification along rings.

All functions take and return (N, C) arrays in the keyframe's lidar frame (x, y, z in metres, then intensity and
ring, and optionally a sweep index); none of them loops over points in Python.
"""

from __future__ import annotations

import zlib

import numpy as np

MIN_RANGE = 0.1  # metres: nuScenes stores rays without a return as points at (almost) the origin


def drop_invalid(points: np.ndarray) -> np.ndarray:
    """Remove no-return points (range < 0.1 m) and non-finite rows from (N, C) points."""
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


def densify_rings(points: np.ndarray, groups: np.ndarray, k: int, max_gap: float) -> np.ndarray:
    """Insert `k` points between azimuth-consecutive returns of each ring, on a Catmull-Rom curve.

    points: (N, C) float, columns x, y, z, intensity, ...; groups: (N,) int, one value per ring (and sweep).
    A pair is bridged only if its ranges differ by at most `max_gap` metres and its azimuth gap is at most 2.5
    times the ring's typical step (no bridging across missing returns); a neighbour across a range jump is
    replaced by the pair's own end point, so an object's curve never bends towards the background.
    Inserted rows interpolate intensity linearly and copy the other columns from the pair's first point.
    Returns the original rows followed by the new ones.
    """
    n = len(points)
    if k == 0 or n < 2:
        return points
    xyz = points[:, :3].astype(np.float64)
    az = np.arctan2(xyz[:, 1], xyz[:, 0])
    rng_ = np.linalg.norm(xyz, axis=1)
    order = np.lexsort((az, groups))
    g, a, r, P = groups[order], az[order], rng_[order], xyz[order]
    same = g[1:] == g[:-1]
    d_az = np.diff(a)
    # the ring's typical angular step, robust to gaps: median of same-ring steps
    steps = d_az[same & (d_az > 0)]
    if steps.size == 0:
        return points
    nominal = float(np.median(steps))
    # pairs (i, i+1) in sorted order, plus each ring's wrap-around pair (last, first) across +-pi
    first = np.flatnonzero(np.concatenate([[True], ~same]))
    last = np.concatenate([first[1:] - 1, [n - 1]])
    i1 = np.concatenate([np.flatnonzero(same), last])
    i2 = np.concatenate([np.flatnonzero(same) + 1, first])
    gap = np.concatenate([d_az[same], a[first] + 2 * np.pi - a[last]])
    ok = (i1 != i2) & (gap <= 2.5 * nominal) & (gap > 0) & (np.abs(r[i1] - r[i2]) <= max_gap)
    i1, i2 = i1[ok], i2[ok]
    if i1.size == 0:
        return points
    # neighbours: previous of i1 and next of i2 within the ring (cyclic), unless across a range jump
    ring_first = np.repeat(first, last - first + 1)
    ring_last = np.repeat(last, last - first + 1)
    prev = np.where(np.arange(n) == ring_first, ring_last, np.arange(n) - 1)
    nxt = np.where(np.arange(n) == ring_last, ring_first, np.arange(n) + 1)
    i0, i3 = prev[i1], nxt[i2]
    i0 = np.where(np.abs(r[i0] - r[i1]) <= max_gap, i0, i1)
    i3 = np.where(np.abs(r[i3] - r[i2]) <= max_gap, i3, i2)
    w = catmull_rom_weights(k)  # (k, 4)
    new_xyz = (
        w[None, :, 0, None] * P[i0][:, None]
        + w[None, :, 1, None] * P[i1][:, None]
        + w[None, :, 2, None] * P[i2][:, None]
        + w[None, :, 3, None] * P[i3][:, None]
    ).reshape(-1, 3)
    src = points[order]
    t = (np.arange(1, k + 1) / (k + 1))[None, :]
    new = np.repeat(src[i1], k, axis=0).astype(points.dtype)
    new[:, :3] = new_xyz
    new[:, 3] = ((1 - t) * src[i1, 3][:, None] + t * src[i2, 3][:, None]).reshape(-1)
    return np.concatenate([points, new])
