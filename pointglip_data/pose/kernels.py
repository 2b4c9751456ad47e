"""Compiled kernels of the pose hot path (numba, one thread): the steps that numpy runs as several passes over
temporaries, or as a sort where a hash table does, cost more than their arithmetic at these sizes (a few
thousand particles or points). Each computes exactly what its numpy definition in the calling module says, in the
same order of summation, so results do not depend on which is used.

Measured in tools/bench_pose.py (profile in docs/benchmarks.md).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True, inline="always")
def _slot(table_keys, table_used, key):
    mask = len(table_keys) - 1
    h = (key * np.int64(-7046029254386353131)) >> np.int64(20)  # a multiplicative hash (wrapping arithmetic)
    i = h & mask
    while table_used[i] and table_keys[i] != key:
        i = (i + 1) & mask
    return i


def _table_size(n: int) -> int:
    return 1 << max(4, int(2 * max(n, 1) - 1).bit_length())


@njit(cache=True, nogil=True)
def _voxel_groups(keys, table_keys, table_used, table_value, inverse):
    n_groups = 0
    for i in range(len(keys)):
        s = _slot(table_keys, table_used, keys[i])
        if not table_used[s]:
            table_used[s] = True
            table_keys[s] = keys[i]
            table_value[s] = n_groups
            n_groups += 1
        inverse[i] = table_value[s]
    return n_groups


def voxel_groups(keys: np.ndarray) -> tuple[np.ndarray, int]:
    """For int64 keys (N,): each key's group (N,) int64 numbered by first occurrence, and the group count (what
    np.unique with return_index / return_inverse and a renumbering by first index give, without the sort)."""
    keys = np.ascontiguousarray(keys, dtype=np.int64)
    size = _table_size(len(keys))
    inverse = np.empty(len(keys), dtype=np.int64)
    n = _voxel_groups(keys, np.zeros(size, np.int64), np.zeros(size, np.bool_), np.zeros(size, np.int64), inverse)
    return inverse, int(n)


@njit(cache=True, nogil=True)
def _kld_count(keys, min_particles, two_eps, z):
    n = len(keys)
    size = 16
    while size < 2 * n:
        size *= 2
    table_keys = np.zeros(size, np.int64)
    table_used = np.zeros(size, np.bool_)
    bins = 0
    for i in range(n):
        s = _slot(table_keys, table_used, keys[i])
        if not table_used[s]:
            table_used[s] = True
            table_keys[s] = keys[i]
            bins += 1
        km1 = max(bins - 1, 1)
        a = 2.0 / (9.0 * km1)
        bound = km1 / two_eps * (1.0 - a + np.sqrt(a) * z) ** 3
        if i + 1 >= max(bound, min_particles):
            return i + 1
    return n


def kld_count(keys: np.ndarray, min_particles: int, epsilon: float, z: float) -> int:
    """The smallest n with n >= max(bound(k(n)), min_particles), k(n) the distinct keys among the first n, bound
    Fox's KLD bound; len(keys) when none is."""
    return int(_kld_count(np.ascontiguousarray(keys, dtype=np.int64), float(min_particles), 2.0 * epsilon, z))


@njit(cache=True, nogil=True)
def _perturb(rot, noise, out):
    for p in range(len(rot)):
        x, y, z = noise[p, 0], noise[p, 1], noise[p, 2]
        angle2 = x * x + y * y + z * z
        angle = np.sqrt(angle2)
        if angle < 1e-6:  # series near 0, as rotations.rotvec_to_matrix
            sinc = 1.0 - angle2 / 6.0
            cosc = 0.5 - angle2 / 24.0
        else:
            sinc = np.sin(angle) / angle
            cosc = (1.0 - np.cos(angle)) / angle2
        c = np.cos(angle)
        e00, e01, e02 = c + cosc * x * x, cosc * x * y - sinc * z, cosc * x * z + sinc * y
        e10, e11, e12 = cosc * x * y + sinc * z, c + cosc * y * y, cosc * y * z - sinc * x
        e20, e21, e22 = cosc * x * z - sinc * y, cosc * y * z + sinc * x, c + cosc * z * z
        for j in range(3):
            r0, r1, r2 = rot[p, 0, j], rot[p, 1, j], rot[p, 2, j]
            out[p, 0, j] = e00 * r0 + e01 * r1 + e02 * r2
            out[p, 1, j] = e10 * r0 + e11 * r1 + e12 * r2
            out[p, 2, j] = e20 * r0 + e21 * r1 + e22 * r2


def perturb(rot: np.ndarray, noise: np.ndarray) -> np.ndarray:
    """Exp(noise_p) @ rot_p for rotations (P, 3, 3) and rotation vectors (P, 3), float64."""
    out = np.empty((len(rot), 3, 3))
    _perturb(np.ascontiguousarray(rot, dtype=np.float64), np.ascontiguousarray(noise, dtype=np.float64), out)
    return out


@njit(cache=True, nogil=True)
def _ess(shifted, beta):
    s1 = 0.0
    s2 = 0.0
    for i in range(len(shifted)):
        e = np.exp(beta * shifted[i])
        s1 += e
        s2 += e * e
    return s1 * s1 / s2


@njit(cache=True, nogil=True)
def _anneal(shifted, target):
    lo, hi = 0.0, 1.0
    while _ess(shifted, hi) > target and hi < 1e7:
        lo, hi = hi, hi * 4
    for _ in range(12):  # ESS within a few % of the target is plenty
        mid = 0.5 * (lo + hi)
        if _ess(shifted, mid) > target:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def anneal_beta(shifted_scores: np.ndarray, target: float) -> float:
    """beta such that exp(beta * s) has effective sample size about `target` (doubling by 4, then 12 bisection
    steps), for scores already shifted to max 0."""
    return float(_anneal(np.ascontiguousarray(shifted_scores, dtype=np.float64), float(target)))


@njit(cache=True, nogil=True)
def score_packed(rows, points, packed, levels, code_bits, lut, n_codes, shape, out):
    """Scores (P,) into `out` from voxel transform rows (3 P, 4), points (N, 3) and the packed field, one loop over
    particles and points without temporaries or branches (data-dependent branches mispredict half the time on
    the first iterations' random poses): coordinates clamp to the grid, whose border voxels are beyond the gate
    (the top level, coherence 0), as the numpy scorer does."""
    m0, m1, m2 = np.float32(shape[0] - 1), np.float32(shape[1] - 1), np.float32(shape[2] - 1)
    s1, s2 = shape[1], shape[2]
    zero = np.float32(0.0)
    n_points = points.shape[0]
    mask = (1 << code_bits) - 1
    for p in range(out.shape[0]):
        a0, a1, a2, a3 = rows[3 * p, 0], rows[3 * p, 1], rows[3 * p, 2], rows[3 * p, 3]
        b0, b1, b2, b3 = rows[3 * p + 1, 0], rows[3 * p + 1, 1], rows[3 * p + 1, 2], rows[3 * p + 1, 3]
        c0, c1, c2, c3 = rows[3 * p + 2, 0], rows[3 * p + 2, 1], rows[3 * p + 2, 2], rows[3 * p + 2, 3]
        total = np.float32(0.0)
        for i in range(n_points):
            x, y, z = points[i, 0], points[i, 1], points[i, 2]
            q0 = min(max(a0 * x + a1 * y + a2 * z + a3, zero), m0)
            q1 = min(max(b0 * x + b1 * y + b2 * z + b3, zero), m1)
            q2 = min(max(c0 * x + c1 * y + c2 * z + c3, zero), m2)
            v = packed[(np.int64(q0) * s1 + np.int64(q1)) * s2 + np.int64(q2)]
            total += levels[v >> code_bits] * lut[i * n_codes + (v & mask)]
        out[p] = total / n_points


def warm_up() -> None:
    """Compile (or load from numba's cache) every kernel on tiny inputs, so no detection's clock pays for it."""
    voxel_groups(np.arange(3, dtype=np.int64))
    kld_count(np.arange(3, dtype=np.int64), 1, 0.2, 2.3)
    perturb(np.eye(3)[None], np.zeros((1, 3)))
    anneal_beta(np.array([-1.0, 0.0]), 1.5)
    out = np.empty(1)
    score_packed(
        np.zeros((3, 4), np.float32), np.zeros((1, 3), np.float32), np.zeros(8, np.uint16),
        np.zeros(256, np.float32), 8, np.ones(1, np.float32), 1, np.array([2, 2, 2], np.int64), out,
    )  # fmt: skip
