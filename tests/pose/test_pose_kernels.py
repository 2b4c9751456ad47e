"""The compiled kernels compute exactly what their numpy definitions (the previous implementations, kept here)
compute: grouping by first occurrence, KLD sample size, Exp(w) R, the annealing bisection."""

from __future__ import annotations

import numpy as np

from pointglip_data.pose.config import FilterSettings
from pointglip_data.pose.features import voxel_filter
from pointglip_data.pose.kernels import anneal_beta, kld_count, perturb, voxel_groups
from pointglip_data.pose.particle_filter import _CELL_HASH, _Z_99, kld_sample_size
from pointglip_data.pose.rotations import random_rotations, rotvec_to_matrix


def voxel_filter_numpy(points, voxel_size, *extra):
    cells = np.floor(points / voxel_size).astype(np.int64)
    cells -= cells.min(axis=0)
    dims = cells.max(axis=0) + 1
    keys = (cells[:, 0] * dims[1] + cells[:, 1]) * dims[2] + cells[:, 2]
    _, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    inverse = rank[inverse.reshape(-1)]
    counts = np.bincount(inverse, minlength=len(order)).astype(np.float64)
    out = []
    for arr in (points, *extra):
        flat = np.asarray(arr, dtype=np.float64).reshape(len(arr), -1)
        sums = np.stack(
            [np.bincount(inverse, weights=flat[:, j], minlength=len(order)) for j in range(flat.shape[1])], 1
        )
        out.append((sums / counts[:, None]).reshape((len(order),) + np.shape(arr)[1:]))
    return tuple(out)


def kld_numpy(rotations, translations, s):
    cells = np.concatenate(
        [
            np.floor(translations / s.kld_bin_translation_m),
            np.floor(rotations[:, :, :2].reshape(-1, 6) / s.kld_bin_rotation_rad),
        ],
        axis=1,
    ).astype(np.int64)
    with np.errstate(over="ignore"):
        keys = cells @ _CELL_HASH
    _, first = np.unique(keys, return_index=True)
    new_bin = np.zeros(len(keys), dtype=np.int64)
    new_bin[first] = 1
    km1 = np.maximum(np.cumsum(new_bin) - 1, 1).astype(np.float64)
    bound = km1 / (2 * s.kld_epsilon) * (1 - 2 / (9 * km1) + np.sqrt(2 / (9 * km1)) * _Z_99) ** 3
    bound = np.maximum(bound, s.min_particles)
    enough = np.nonzero(np.arange(1, len(keys) + 1) >= bound)[0]
    return int(enough[0] + 1) if len(enough) else len(keys)


def anneal_numpy(s, target):
    def ess(beta):
        w = np.exp(beta * s)
        w /= w.sum()
        return 1.0 / np.sum(w**2)

    lo, hi = 0.0, 1.0
    while ess(hi) > target and hi < 1e7:
        lo, hi = hi, hi * 4
    for _ in range(12):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ess(mid) > target else (lo, mid)
    return 0.5 * (lo + hi)


def test_voxel_filter_is_the_numpy_definition():
    rng = np.random.default_rng(0)
    points = rng.normal(0, 0.05, (6000, 3))
    extra = (rng.random((6000, 3)), rng.integers(0, 640, (6000, 2)))
    for got, want in zip(voxel_filter(points, 0.004, *extra), voxel_filter_numpy(points, 0.004, *extra)):
        np.testing.assert_array_equal(got, want)
    inverse, n = voxel_groups(np.array([7, 3, 7, 9, 3, 3], dtype=np.int64))
    assert n == 3 and inverse.tolist() == [0, 1, 0, 2, 1, 1]


def test_kld_count_is_the_numpy_definition():
    rng = np.random.default_rng(1)
    s = FilterSettings()
    base = random_rotations(1, rng)
    for parents, spread in [(300, 0.02), (300, 0.06), (3000, 0.3), (5, 0.001)]:
        idx = rng.integers(0, parents, 3000)
        rot = (rotvec_to_matrix(rng.normal(0, spread * 3, (parents, 3))) @ base)[idx]
        t = rng.normal(0, spread * 0.1, (parents, 3))[idx]
        assert kld_sample_size(rot, t, s) == kld_numpy(rot, t, s)
    assert kld_count(np.zeros(500, np.int64), 200, 0.2, _Z_99) == 200  # one bin: the minimum


def test_perturb_and_anneal_are_the_numpy_definitions():
    rng = np.random.default_rng(2)
    rot = random_rotations(2000, rng)
    noise = rng.normal(0, 0.4, (2000, 3))
    noise[:5] = 0.0  # the series branch at angle 0
    np.testing.assert_allclose(perturb(rot, noise), rotvec_to_matrix(noise) @ rot, atol=1e-14)
    for power in (1, 4, 20):
        s = rng.random(3000) ** power
        s = s - s.max()
        assert anneal_beta(s, 300.0) == anneal_numpy(s, 300.0)
