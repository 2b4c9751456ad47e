"""clearmot.accumulate against a plain transcription of motmetrics 1.4.0's MOTAccumulator.update (per scene, per
frame, with scipy's assignment on motmetrics' expensive-edge matrix), on random frames full of conflicts; the devkit
itself is compared in tests/interop/test_tracking_devkit.py."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from pointglip_data.evaluate3d.clearmot import ClassFrames, _expensive, accumulate


def reference(frames: list[tuple[list[int], list[int], np.ndarray]]) -> dict:
    """frames: (object ids, hypothesis ids, distance matrix with NaN for no edge), one scene, in time order."""
    m: dict[int, int] = {}
    counts = {"MATCH": 0, "SWITCH": 0, "MISS": 0, "FP": 0}
    dsum = 0.0
    for oids, hids, dists in frames:
        dists = dists.copy()
        o_mask = np.zeros(len(oids), bool)
        h_mask = np.zeros(len(hids), bool)
        if len(oids) and len(hids):
            for i, o in enumerate(oids):
                if o not in m:
                    continue
                js = [j for j, h in enumerate(hids) if not h_mask[j] and h == m[o]]
                if js and np.isfinite(dists[i, js[0]]):
                    j = js[0]
                    o_mask[i] = h_mask[j] = True
                    counts["MATCH"] += 1
                    dsum += dists[i, j]
            dists[o_mask, :] = np.nan
            dists[:, h_mask] = np.nan
            rids, cids = linear_sum_assignment(_expensive(dists))
            for i, j in zip(rids, cids):
                if not np.isfinite(dists[i, j]):
                    continue
                o, h = oids[i], hids[j]
                counts["SWITCH" if o in m and m[o] != h else "MATCH"] += 1
                dsum += dists[i, j]
                o_mask[i] = h_mask[j] = True
                m[o] = h
        counts["MISS"] += int((~o_mask).sum())
        counts["FP"] += int((~h_mask).sum())
    return {**counts, "D": dsum}


@pytest.mark.parametrize("seed", range(12))
def test_accumulate_equals_the_accumulator_loop(seed) -> None:
    rng = np.random.default_rng(seed)
    n_frames, n_obj, n_hyp = 12, 6, 9
    g_frame, g_obj, p_frame, p_hyp, p_score, pairs = [], [], [], [], [], []
    frames = []
    for f in range(n_frames):
        objs = sorted(rng.choice(n_obj, int(rng.integers(0, n_obj + 1)), replace=False).tolist())
        hyps = sorted(rng.choice(n_hyp, int(rng.integers(0, n_hyp + 1)), replace=False).tolist())
        d = np.round(rng.random((len(objs), len(hyps))) * 3, 2)  # ties on purpose; >= 2 is no edge
        g0, p0 = len(g_frame), len(p_frame)
        g_frame += [f] * len(objs)
        g_obj += objs
        p_frame += [f] * len(hyps)
        p_hyp += hyps
        p_score += rng.choice([0.2, 0.5, 0.8], len(hyps)).tolist()
        for i in range(len(objs)):
            for j in range(len(hyps)):
                if d[i, j] < 2:
                    pairs.append((g0 + i, p0 + j, d[i, j]))
        frames.append((objs, hyps, np.where(d < 2, d, np.nan)))
    pg, pp, pd = (np.array(x) for x in zip(*pairs)) if pairs else (np.zeros(0, int),) * 2 + (np.zeros(0),)
    cf = ClassFrames(
        np.array(g_frame, dtype=np.int64), np.array(g_obj, dtype=np.int64), np.array(p_frame, dtype=np.int64),
        np.array(p_hyp, dtype=np.int64), np.array(p_score), pg.astype(np.int64), pp.astype(np.int64),
        pd.astype(float), n_obj,
    )  # fmt: skip
    score = np.array(p_score)
    for th in (None, 0.5, 0.8):
        keep = np.ones(len(score), bool) if th is None else score >= th
        sub, k = [], 0
        for objs, hyps, d in frames:
            sel = keep[k : k + len(hyps)]
            sub.append((objs, [h for h, s in zip(hyps, sel) if s], d[:, sel]))
            k += len(hyps)
        ref = reference(sub)
        ev = accumulate(cf, th)
        got = (ev.num_matches, ev.num_switches, ev.num_misses, ev.num_false_positives)
        assert got == (ref["MATCH"], ref["SWITCH"], ref["MISS"], ref["FP"]), (th, got, ref)
        assert ev.distance_sum == pytest.approx(ref["D"], abs=1e-12)
