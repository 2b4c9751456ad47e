"""Reductions over groups of rows (segments), the building block of batched per-box work without Python loops.

`groups` is an (N,) int64 array of group ids in [0, G); results are (G, ...) with a fill value for empty groups.
"""

from __future__ import annotations

import numpy as np


def group_order(groups: np.ndarray, num_groups: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stable order (N,) that sorts rows by group, the start (G,) and count (G,) of each group in that order."""
    groups = np.asarray(groups, dtype=np.int64)
    order = np.argsort(groups, kind="stable")
    counts = np.bincount(groups, minlength=num_groups).astype(np.int64)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    return order, starts, counts


def group_reduce(values: np.ndarray, groups: np.ndarray, num_groups: int, op: str, fill: float = np.nan) -> np.ndarray:
    """min / max / sum / mean of `values` (N, ...) per group -> (G, ...) float64; `fill` where a group is empty."""
    values = np.asarray(values, dtype=np.float64)
    order, starts, counts = group_order(groups, num_groups)
    out = np.full((num_groups,) + values.shape[1:], fill, dtype=np.float64)
    nonempty = counts > 0
    if not nonempty.any():
        return out
    v = values[order]
    s = starts[nonempty]
    if op == "min":
        out[nonempty] = np.minimum.reduceat(v, s, axis=0)
    elif op == "max":
        out[nonempty] = np.maximum.reduceat(v, s, axis=0)
    elif op in ("sum", "mean"):
        total = np.add.reduceat(v, s, axis=0)
        if op == "mean":
            total = total / counts[nonempty].reshape((-1,) + (1,) * (values.ndim - 1))
        out[nonempty] = total
    else:
        raise ValueError(f"unknown reduction {op!r}")
    if op == "sum":
        out[~nonempty] = 0.0 if np.isnan(fill) else fill
    return out


def group_quantile(values: np.ndarray, groups: np.ndarray, num_groups: int, q: float) -> np.ndarray:
    """Lower q-quantile (nearest rank, no interpolation) of `values` (N,) per group -> (G,); NaN for empty groups."""
    values = np.asarray(values, dtype=np.float64)
    groups = np.asarray(groups, dtype=np.int64)
    order = np.lexsort((values, groups))
    counts = np.bincount(groups, minlength=num_groups)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    out = np.full(num_groups, np.nan)
    ok = counts > 0
    pick = starts[ok] + np.floor(q * (counts[ok] - 1)).astype(np.int64)
    out[ok] = values[order[pick]]
    return out
