"""CLEAR-MOT accumulation of one class at one score threshold, as motmetrics 1.4.0's MOTAccumulator does it for the
nuScenes devkit (`MOTAccumulatorCustom`, one accumulator per scene), on arrays.

The accumulator's rules, per frame: (1) an object matched before (to hypothesis m[o], its latest match in the scene)
keeps it when m[o] is in the frame within the distance gate; (2) the rest are matched by a minimum-cost assignment
(scipy's linear_sum_assignment on the frame's distance matrix, non-edges replaced by motmetrics' large constant);
a match is a SWITCH when the object's previous match was another hypothesis, else a MATCH; unmatched objects are
MISSes and unmatched hypotheses FPs.

Vectorised: a candidate pair (object, hypothesis within the gate) whose object and hypothesis have no other
candidate in the frame is matched whatever the state (an isolated edge belongs to every maximum assignment), so only
frames with a conflict (an object or hypothesis with two candidates) run the sequential rules, in time order, and
build the devkit's exact frame matrix for the assignment. SWITCHes are then labelled on the sorted matches at once.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class ClassFrames:
    """One class's boxes over all scenes after filtering and interpolation, in the devkit's frame order.

    Frames are numbered globally (scene by scene, each scene's keyframes in time order); objects (GT tracks) and
    hypotheses (predicted tracks) are numbered globally, so no id is shared between scenes. Boxes of a frame are in
    the devkit's list order; `pair_*` are the candidate pairs (distance < the threshold) of each frame.
    """

    g_frame: np.ndarray  # (G,) int64, ascending
    g_obj: np.ndarray  # (G,) int64
    p_frame: np.ndarray  # (P,) int64, ascending
    p_hyp: np.ndarray  # (P,) int64
    p_score: np.ndarray  # (P,) float64, the track's mean score (interpolated boxes: interpolated)
    pair_g: np.ndarray  # (K,) int64 index into the g_ arrays
    pair_p: np.ndarray  # (K,) int64 index into the p_ arrays
    pair_d: np.ndarray  # (K,) float64 centre distance, < the threshold
    num_objects: int  # distinct GT tracks


@dataclass(frozen=True)
class Events:
    """The counts and per-object statistics motmetrics computes from one threshold's events."""

    num_frames: int
    num_objects: int  # GT boxes
    num_matches: int  # MATCH events
    num_switches: int
    num_false_positives: int
    num_misses: int
    distance_sum: float  # over MATCH and SWITCH events
    mostly_tracked: int
    mostly_lost: int
    num_fragmentations: int
    tid: float
    lgd: float
    match_scores: np.ndarray  # scores of the hypotheses in MATCH events (the devkit's threshold inference)


def _expensive(costs: np.ndarray) -> np.ndarray:
    """motmetrics' `add_expensive_edges`: NaN entries become a constant no optimal assignment prefers."""
    valid = np.isfinite(costs)
    if valid.all():
        return costs.copy()
    if not valid.any():
        return np.zeros_like(costs)
    r = min(costs.shape)
    c = np.abs(costs[valid]).max() + 1
    return np.where(valid, costs, 2 * r * c + 1)


def accumulate(cf: ClassFrames, threshold: float | None) -> Events:
    """The events of the class's frames with the hypotheses scoring >= threshold (None: all)."""
    keep_p = np.ones(len(cf.p_frame), dtype=bool) if threshold is None else cf.p_score >= threshold
    vp = keep_p[cf.pair_p]
    pg, pp, pd = cf.pair_g[vp], cf.pair_p[vp], cf.pair_d[vp]
    ng, np_ = len(cf.g_frame), len(cf.p_frame)
    deg_g = np.bincount(pg, minlength=ng)
    deg_p = np.bincount(pp, minlength=np_)
    pair_frame = cf.g_frame[pg]
    conflict = (deg_g[pg] > 1) | (deg_p[pp] > 1)
    conflict_frames = np.unique(pair_frame[conflict])
    in_conflict = np.isin(pair_frame, conflict_frames)
    # matches outside conflict frames: every candidate pair
    m_g, m_p, m_d = [pg[~in_conflict]], [pp[~in_conflict]], [pd[~in_conflict]]
    if len(conflict_frames):
        cg, cp, cd = _conflict_matches(cf, keep_p, pg, pp, pd, in_conflict, conflict_frames, m_g[0], m_p[0])
        m_g.append(cg)
        m_p.append(cp)
        m_d.append(cd)
    mg, mp, md = np.concatenate(m_g), np.concatenate(m_p), np.concatenate(m_d)
    # SWITCH: the object's previous match (in time) was another hypothesis
    obj = cf.g_obj[mg]
    order = np.lexsort((cf.g_frame[mg], obj))
    o_s, h_s = obj[order], cf.p_hyp[mp[order]]
    switch_sorted = np.zeros(len(order), dtype=bool)
    switch_sorted[1:] = (o_s[1:] == o_s[:-1]) & (h_s[1:] != h_s[:-1])
    is_switch = np.empty(len(order), dtype=bool)
    is_switch[order] = switch_sorted
    n_match = len(mg)
    n_switch = int(is_switch.sum())
    n_pred = int(keep_p.sum())
    frames = np.unique(np.concatenate([cf.g_frame, cf.p_frame[keep_p]]))
    per_obj = _object_statistics(cf, mg)
    return Events(
        num_frames=len(frames),
        num_objects=ng,
        num_matches=n_match - n_switch,
        num_switches=n_switch,
        num_false_positives=n_pred - n_match,
        num_misses=ng - n_match,
        distance_sum=float(md.sum()),
        mostly_tracked=per_obj[0],
        mostly_lost=per_obj[1],
        num_fragmentations=per_obj[2],
        tid=per_obj[3],
        lgd=per_obj[4],
        match_scores=cf.p_score[mp[~is_switch]],
    )


def _conflict_matches(cf, keep_p, pg, pp, pd, in_conflict, conflict_frames, nc_g, nc_p):
    """Matches of the frames with a conflict, by the accumulator's sequential rules, in time order."""
    from scipy.optimize import linear_sum_assignment  # heavy import, needed only here

    # the latest non-conflict match of each object before a frame: sorted (object, frame) keys
    nc_obj = cf.g_obj[nc_g]
    nc_frame = cf.g_frame[nc_g]
    nc_order = np.lexsort((nc_frame, nc_obj))
    nc_obj, nc_frame, nc_hyp = nc_obj[nc_order], nc_frame[nc_order], cf.p_hyp[nc_p[nc_order]]
    big = np.int64(1) << 40
    nc_key = nc_obj * big + nc_frame
    latest: dict[int, tuple[int, int]] = {}  # object -> (frame, hypothesis) of its latest match in a conflict frame
    g_lo = np.searchsorted(cf.g_frame, conflict_frames, side="left")
    g_hi = np.searchsorted(cf.g_frame, conflict_frames, side="right")
    p_lo = np.searchsorted(cf.p_frame, conflict_frames, side="left")
    p_hi = np.searchsorted(cf.p_frame, conflict_frames, side="right")
    cpf = cf.g_frame[pg[in_conflict]]
    cpg, cpp, cpd = pg[in_conflict], pp[in_conflict], pd[in_conflict]
    c_lo = np.searchsorted(cpf, conflict_frames, side="left")
    c_hi = np.searchsorted(cpf, conflict_frames, side="right")
    out_g: list[int] = []
    out_p: list[int] = []
    out_d: list[float] = []
    for k, f in enumerate(conflict_frames.tolist()):
        rows = np.arange(g_lo[k], g_hi[k])
        cols = np.arange(p_lo[k], p_hi[k])
        cols = cols[keep_p[cols]]
        dist = np.full((len(rows), len(cols)), np.nan)
        sl = slice(c_lo[k], c_hi[k])
        ri = cpg[sl] - g_lo[k]
        ci = np.searchsorted(cols, cpp[sl])
        dist[ri, ci] = cpd[sl]
        oids = cf.g_obj[rows]
        hids = cf.p_hyp[cols]
        cand = np.unique(ri)  # rows with a candidate: only they can match (in frame order)
        # m[o]: the latest match of each object of the frame before it
        q = oids[cand] * big + f
        pos = np.searchsorted(nc_key, q, side="left") - 1
        ok = pos >= 0
        ok[ok] = nc_obj[pos[ok]] == oids[cand][ok]
        h_mask = np.zeros(len(cols), dtype=bool)
        o_mask = np.zeros(len(rows), dtype=bool)
        for t, i in enumerate(cand.tolist()):
            o = int(oids[i])
            prev = (int(nc_frame[pos[t]]), int(nc_hyp[pos[t]])) if ok[t] else None
            c = latest.get(o)
            if c is not None and (prev is None or c[0] > prev[0]):
                prev = c
            if prev is None:
                continue
            js = np.flatnonzero(~h_mask & (hids == prev[1]))
            if len(js) == 0:
                continue
            j = int(js[0])
            if np.isfinite(dist[i, j]):
                o_mask[i] = True
                h_mask[j] = True
                out_g.append(int(rows[i]))
                out_p.append(int(cols[j]))
                out_d.append(float(dist[i, j]))
                latest[o] = (f, int(hids[j]))
        dist[o_mask, :] = np.nan
        dist[:, h_mask] = np.nan
        if np.isfinite(dist).any():
            rids, cids = linear_sum_assignment(_expensive(dist))
            fin = np.isfinite(dist[rids, cids])
            for i, j in zip(rids[fin].tolist(), cids[fin].tolist()):
                out_g.append(int(rows[i]))
                out_p.append(int(cols[j]))
                out_d.append(float(dist[i, j]))
                latest[int(oids[i])] = (f, int(hids[j]))
    return (
        np.asarray(out_g, dtype=np.int64),
        np.asarray(out_p, dtype=np.int64),
        np.asarray(out_d, dtype=np.float64),
    )


def _object_statistics(cf: ClassFrames, matched_g: np.ndarray) -> tuple[int, int, int, float, float]:
    """MT, ML, FRAG, TID, LGD from which GT boxes were matched (each object's boxes lie in consecutive frames)."""
    ng = len(cf.g_frame)
    if ng == 0:
        return 0, 0, 0, float("nan"), float("nan")
    hit = np.zeros(ng, dtype=bool)
    hit[matched_g] = True
    order = np.lexsort((cf.g_frame, cf.g_obj))
    obj, h = cf.g_obj[order], hit[order]
    start = np.r_[True, obj[1:] != obj[:-1]]
    first = np.flatnonzero(start)
    seg = np.cumsum(start) - 1  # object number of each sorted box
    n_obj = len(first)
    freq = np.bincount(seg, minlength=n_obj)
    tracked = np.bincount(seg, weights=h, minlength=n_obj)
    ratio = tracked / freq
    mt = int((ratio >= 0.8).sum())
    ml = int((ratio < 0.2).sum())
    matched_obj = tracked > 0
    # runs of equal hit values within an object
    run_start = start | np.r_[True, h[1:] != h[:-1]]
    run_id = np.cumsum(run_start) - 1
    run_len = np.bincount(run_id)
    run_hit = h[run_start]
    run_obj = seg[run_start]
    n_hit_runs = np.bincount(run_obj, weights=run_hit, minlength=n_obj).astype(np.int64)
    frag = int(np.maximum(n_hit_runs - 1, 0).sum())
    gap = np.zeros(n_obj, dtype=np.int64)
    miss_runs = ~run_hit
    np.maximum.at(gap, run_obj[miss_runs], run_len[miss_runs])
    # first hit position within the object (sorted boxes are the object's consecutive frames)
    pos_in_obj = np.arange(ng) - first[seg]
    first_hit = np.full(n_obj, ng, dtype=np.int64)
    np.minimum.at(first_hit, seg[h], pos_in_obj[h])
    n_matched = int(matched_obj.sum())
    if n_matched == 0:
        return mt, ml, frag, float("nan"), float("nan")
    tid = float((first_hit[matched_obj] * 0.5).sum()) / n_matched
    lgd = float((gap[matched_obj] * 0.5).sum()) / n_matched
    return mt, ml, frag, tid, lgd
