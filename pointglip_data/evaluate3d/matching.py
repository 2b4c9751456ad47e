"""Greedy centre-distance matching of one class, for several thresholds at once, without a loop over boxes.

The devkit walks predictions in descending score order and gives each the nearest (bird's-eye centre distance)
still-unmatched ground-truth box of its sample, a match when that distance is below the threshold; equal distances go
to the earlier ground-truth box. Only (prediction, GT) pairs closer than the threshold can ever match, and matching
in one sample never affects another, so this module keeps just those pairs, sorted by (prediction rank, distance, GT
index), and resolves conflicts in rounds: round k takes the k-th candidate prediction of every sample at once.
"""

from __future__ import annotations

import numpy as np

from pointglip_data.evaluate3d.geometry import center_distance

PAIR_CHUNK = 1 << 22  # (prediction, GT) pairs measured at once: bounds the temporary memory


def processing_order(score: np.ndarray) -> np.ndarray:
    """(P,) indices in the devkit's order: descending score, equal scores by descending list position.

    The devkit sorts (score, position) tuples ascending and reverses the list.
    """
    return np.lexsort((np.arange(len(score)), score))[::-1]


def candidate_pairs(
    pred_sample: np.ndarray, pred_xy: np.ndarray, gt_sample: np.ndarray, gt_xy: np.ndarray, max_dist: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(pred, gt, distance) of every same-sample pair closer than `max_dist`; `gt_sample` must be ascending."""
    lo = np.searchsorted(gt_sample, pred_sample, side="left")
    n = np.searchsorted(gt_sample, pred_sample, side="right") - lo
    out_p, out_g, out_d = [], [], []
    ends = np.cumsum(n)
    start = 0
    while start < len(n):
        # as many predictions as fit PAIR_CHUNK pairs (at least one)
        stop = max(int(np.searchsorted(ends, (ends[start - 1] if start else 0) + PAIR_CHUNK, side="right")), start + 1)
        nn = n[start:stop]
        p = np.repeat(np.arange(start, stop), nn)
        first = np.cumsum(nn) - nn
        g = np.repeat(lo[start:stop] - first, nn) + np.arange(nn.sum())
        d = center_distance(pred_xy[p], gt_xy[g])
        close = d < max_dist
        out_p.append(p[close])
        out_g.append(g[close])
        out_d.append(d[close])
        start = stop
    if not out_p:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
    return np.concatenate(out_p), np.concatenate(out_g), np.concatenate(out_d)


def greedy_match(
    pred_sample: np.ndarray,
    pred_xy: np.ndarray,
    rank: np.ndarray,
    gt_sample: np.ndarray,
    gt_xy: np.ndarray,
    dist_ths: tuple[float, ...],
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per threshold: (matched GT index (P,) int64, -1 for a false positive; its centre distance (P,), NaN if none).

    pred_*: P predictions of one class, `rank` their processing position (0 first); gt_*: the class's G ground-truth
    boxes sorted by sample (ties in distance go to the lower GT index, i.e. the earlier one in its sample).
    """
    P, G = len(pred_sample), len(gt_sample)
    p, g, d = candidate_pairs(pred_sample, pred_xy, gt_sample, gt_xy, max(dist_ths))
    order = np.lexsort((g, d, rank[p]))
    p, g, d = p[order], g[order], d[order]
    out = []
    for th in dist_ths:
        sel = d < th
        pp, gg, dd = p[sel], g[sel], d[sel]
        matched = np.full(P, -1, dtype=np.int64)
        dist = np.full(P, np.nan)
        if len(pp):
            _resolve(pp, gg, dd, pred_sample, rank, G, matched, dist)
        out.append((matched, dist))
    return out


def _resolve(
    pp: np.ndarray,
    gg: np.ndarray,
    dd: np.ndarray,
    pred_sample: np.ndarray,
    rank: np.ndarray,
    n_gt: int,
    matched: np.ndarray,
    dist: np.ndarray,
) -> None:
    """Fill `matched` / `dist` from pairs grouped by prediction in rank order (each group sorted by distance, GT)."""
    starts = np.flatnonzero(np.r_[True, pp[1:] != pp[:-1]])
    ends = np.r_[starts[1:], len(pp)]
    cand = pp[starts]  # candidate predictions, in rank order
    # ordinal of each candidate among the candidates of its sample (in rank order)
    by_sample = np.lexsort((rank[cand], pred_sample[cand]))
    s_sorted = pred_sample[cand][by_sample]
    group_start = np.flatnonzero(np.r_[True, s_sorted[1:] != s_sorted[:-1]])
    ordinal_sorted = np.arange(len(cand)) - np.repeat(group_start, np.diff(np.r_[group_start, len(cand)]))
    ordinal = np.empty(len(cand), dtype=np.int64)
    ordinal[by_sample] = ordinal_sorted
    taken = np.zeros(n_gt, dtype=bool)
    rounds = np.argsort(ordinal, kind="stable")
    bounds = np.searchsorted(ordinal[rounds], np.arange(ordinal.max() + 2))
    width = ends - starts
    for k in range(len(bounds) - 1):
        idx = rounds[bounds[k] : bounds[k + 1]]  # one candidate per sample: no conflict inside a round
        lo, w = starts[idx], width[idx]
        if w.max() == 1 and not taken[gg[lo]].any():
            pair = lo
            ok = np.ones(len(idx), dtype=bool)
        else:
            cols = np.arange(w.max())
            grid = lo[:, None] + cols[None, :]
            valid = cols[None, :] < w[:, None]
            free = valid & ~taken[gg[np.where(valid, grid, lo[:, None])]]
            ok = free.any(axis=1)
            pair = lo + np.argmax(free, axis=1)
        pair, who = pair[ok], cand[idx[ok]]
        matched[who] = gg[pair]
        dist[who] = dd[pair]
        taken[gg[pair]] = True
