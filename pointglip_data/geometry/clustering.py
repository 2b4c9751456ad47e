"""Euclidean clustering as connected components of occupied voxels (26-neighbourhood), batched over groups.

Two points share a cluster when a chain of occupied voxels, each touching the next by a face, edge or corner, joins
their voxels: single-linkage clustering at a distance between one voxel edge and about two voxel diagonals, in a
few sorts and binary searches for any number of groups (one set of points per 2D box, say) at once.
"""

from __future__ import annotations

import numpy as np

# Half of the 26 neighbour offsets (the other half are their negatives): an undirected edge needs only one.
_OFFSETS = np.array(
    [(dx, dy, dz) for dx in (-1, 0, 1) for dy in (-1, 0, 1) for dz in (-1, 0, 1) if (dx, dy, dz) > (0, 0, 0)],
    dtype=np.int64,
)


def voxel_connected_components(
    points: np.ndarray, voxel_size: float | np.ndarray, groups: np.ndarray | None = None
) -> tuple[np.ndarray, int]:
    """Cluster label (N,) int64 in [0, C) of each point (N, 3) and the number of clusters C.

    voxel_size: metres, a scalar or one value per point (constant within a group, e.g. growing with range).
    groups: (N,) int64; points of different groups never share a cluster (None: one group). Labels are numbered
    in order of each cluster's first voxel (sorted by group, then voxel), so they are deterministic.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    p = np.asarray(points, dtype=np.float64)
    n = len(p)
    if n == 0:
        return np.zeros(0, dtype=np.int64), 0
    size = np.broadcast_to(np.asarray(voxel_size, dtype=np.float64), (n,))
    coords = np.floor(p / size[:, None]).astype(np.int64)
    g = np.zeros(n, dtype=np.int64) if groups is None else np.asarray(groups, dtype=np.int64)
    coords -= coords.min(axis=0) - 1  # >= 1, so every neighbour offset stays in range
    radix = coords.max(axis=0) + 2
    if float(g.max() + 1) * float(radix.prod()) >= 2.0**62:
        raise ValueError("voxel grid too large for 64-bit keys: use larger voxels or fewer groups")
    keys = ((g * radix[0] + coords[:, 0]) * radix[1] + coords[:, 1]) * radix[2] + coords[:, 2]
    voxels, inverse = np.unique(keys, return_inverse=True)
    steps = (_OFFSETS[:, 0] * radix[1] + _OFFSETS[:, 1]) * radix[2] + _OFFSETS[:, 2]
    neighbour = voxels[None, :] + steps[:, None]  # (13, V)
    at = np.minimum(np.searchsorted(voxels, neighbour), len(voxels) - 1)
    hit = voxels[at] == neighbour
    src = np.broadcast_to(np.arange(len(voxels)), neighbour.shape)[hit]
    dst = at[hit]
    nv = len(voxels)
    graph = coo_matrix((np.ones(len(src), dtype=np.int8), (src, dst)), shape=(nv, nv))
    count, voxel_label = connected_components(graph, directed=False)
    # renumber by first voxel so labels do not depend on scipy's traversal order
    first = np.full(count, nv, dtype=np.int64)
    np.minimum.at(first, voxel_label, np.arange(nv))
    rank = np.empty(count, dtype=np.int64)
    rank[np.argsort(first, kind="stable")] = np.arange(count)
    return rank[voxel_label][inverse], int(count)
