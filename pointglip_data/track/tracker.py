"""The greedy closest-distance tracker on arrays: one scene's keyframes in time order, global frame.

Per keyframe: predict each live track's centre with its velocity over the time since the last keyframe, pair
detections and tracks of the same class (`candidate_pairs`) whose bird's-eye centre distance is under the class gate, take pairs
greedily by ascending distance (`greedy_pairs`), update matched tracks, age the others (death after `max_age`
keyframes without a detection) and start tracks from unmatched detections. Vectorised per keyframe: the work is
numpy on arrays of candidate pairs; the only Python loop is over keyframes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pointglip_data.evaluate3d.config import DETECTION_NAMES
from pointglip_data.track.settings import TrackSettings


def greedy_pairs(det: np.ndarray, trk: np.ndarray, dist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The pairs global greedy matching picks from candidate pairs (det[k], trk[k]) at distance dist[k].

    Global greedy (take the closest remaining pair, drop its detection and track, repeat) is computed in rounds:
    a pair that is the closest of both its detection and its track is taken by greedy, so each round takes all such
    mutual-nearest pairs and removes the pairs they block. Ties are broken by candidate order. Returns the chosen
    (det, trk) index arrays.
    """
    order = np.lexsort((np.arange(len(dist)), dist))
    det, trk = det[order], trk[order]
    nd = int(det.max()) + 1 if len(det) else 0
    nt = int(trk.max()) + 1 if len(trk) else 0
    out_d, out_t = [], []
    while len(det):
        # first occurrence of each detection / track in the sorted list = its nearest remaining pair (a reversed
        # fancy assignment keeps the first write)
        pos = np.arange(len(det))
        first_d = np.empty(nd, dtype=np.int64)
        first_d[det[::-1]] = pos[::-1]
        first_t = np.empty(nt, dtype=np.int64)
        first_t[trk[::-1]] = pos[::-1]
        take = (first_d[det] == pos) & (first_t[trk] == pos)
        td, tt = det[take], trk[take]
        out_d.append(td)
        out_t.append(tt)
        used_d = np.zeros(nd, dtype=bool)
        used_d[td] = True
        used_t = np.zeros(nt, dtype=bool)
        used_t[tt] = True
        keep = ~(used_d[det] | used_t[trk])
        det, trk = det[keep], trk[keep]
    if not out_d:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    return np.concatenate(out_d), np.concatenate(out_t)


def candidate_pairs(
    d_xy: np.ndarray, d_label: np.ndarray, t_xy: np.ndarray, t_label: np.ndarray, gate: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Detection / track pairs of the same class closer than the class gate: (det, trk, distance) arrays.

    d_xy (N, 2) and t_xy (M, 2) bird's-eye centres, metres; gate (C,) per label. A sort on (label, x) gives each
    detection the window of tracks within its gate in x; only those pairs get a distance (no N x M matrix).
    """
    shift = 1e7  # separates the classes on the sorted axis (global coordinates are far below this)
    key_t = t_label * shift + t_xy[:, 0]
    order = np.argsort(key_t, kind="stable")
    ks = key_t[order]
    g = gate[d_label]
    key_d = d_label * shift + d_xy[:, 0]
    lo = np.searchsorted(ks, key_d - g, side="left")
    hi = np.searchsorted(ks, key_d + g, side="right")
    cnt = hi - lo
    det = np.repeat(np.arange(len(d_xy)), cnt)
    trk = order[np.repeat(lo - np.cumsum(cnt) + cnt, cnt) + np.arange(int(cnt.sum()))]
    dx = d_xy[det, 0] - t_xy[trk, 0]
    dy = d_xy[det, 1] - t_xy[trk, 1]
    dist = np.sqrt(dx * dx + dy * dy)
    ok = dist < g[det]
    return det[ok], trk[ok], dist[ok]


@dataclass(frozen=True, eq=False)
class SceneTracks:
    """The track of each input detection of one scene: -1 where none was written (below min_score / birth_score,
    or on a track with fewer than min_hits hits yet), else a track number unique within the scene."""

    track: np.ndarray  # (N,) int64
    num_tracks: int


def track_scene_arrays(
    frame: np.ndarray,
    time_s: np.ndarray,
    centre: np.ndarray,
    velocity: np.ndarray,
    label: np.ndarray,
    score: np.ndarray,
    settings: TrackSettings,
) -> SceneTracks:
    """Track one scene's detections.

    frame: (N,) int64 keyframe index of each detection (0..F-1, in time order); time_s: (F,) keyframe times, seconds;
    centre: (N, 3) global box centres, metres; velocity: (N, 2) global m/s; label: (N,) index into DETECTION_NAMES;
    score: (N,) detection scores.
    """
    n = len(frame)
    out = np.full(n, -1, dtype=np.int64)
    gate_of_label = np.zeros(len(DETECTION_NAMES))
    for name, g in settings.gate.items():
        gate_of_label[DETECTION_NAMES.index(name)] = g
    usable = (score >= settings.min_score) & (gate_of_label[label] > 0)
    order = np.argsort(frame, kind="stable")
    bounds = np.searchsorted(frame[order], np.arange(len(time_s) + 1))
    # live tracks: predicted centre, velocity, label, keyframes since the last detection, hits, id, last centre/time
    t_pos = np.zeros((0, 2))
    t_vel = np.zeros((0, 2))
    t_label = np.zeros(0, dtype=np.int64)
    t_age = np.zeros(0, dtype=np.int64)
    t_hits = np.zeros(0, dtype=np.int64)
    t_id = np.zeros(0, dtype=np.int64)
    t_last = np.zeros((0, 2))
    t_last_time = np.zeros(0)
    next_id = 0
    prev_time = None
    for f in range(len(time_s)):
        idx = order[bounds[f] : bounds[f + 1]]
        idx = idx[usable[idx]]
        now = float(time_s[f])
        if prev_time is not None and len(t_pos):
            t_pos = t_pos + t_vel * (now - prev_time)
        prev_time = now
        d_xy = centre[idx, :2]
        d_label = label[idx]
        if len(idx) and len(t_pos):
            md, mt = greedy_pairs(*candidate_pairs(d_xy, d_label, t_pos, t_label, gate_of_label))
        else:
            md = mt = np.zeros(0, dtype=np.int64)
        # matched tracks: new centre, velocity (the detection's, else from the track's history)
        det_vel = velocity[idx[md]]
        if settings.history_velocity and len(md):
            dt = now - t_last_time[mt]
            hist = (d_xy[md] - t_last[mt]) / np.maximum(dt, 1e-6)[:, None]
            zero = ~np.any(det_vel != 0, axis=1)
            det_vel = np.where(zero[:, None], hist, det_vel)
        t_pos[mt] = d_xy[md]
        t_vel[mt] = det_vel
        t_last[mt] = d_xy[md]
        t_last_time[mt] = now
        t_hits[mt] += 1
        matched = np.zeros(len(t_pos), dtype=bool)
        matched[mt] = True
        t_age = np.where(matched, 0, t_age + 1)
        written = mt[t_hits[mt] >= settings.min_hits]
        out[idx[md[t_hits[mt] >= settings.min_hits]]] = t_id[written]
        # births
        free = np.ones(len(idx), dtype=bool)
        free[md] = False
        born = np.flatnonzero(free & (score[idx] >= settings.birth_score))
        nb = len(born)
        new_id = np.arange(next_id, next_id + nb, dtype=np.int64)
        next_id += nb
        if settings.min_hits <= 1:
            out[idx[born]] = new_id
        alive = t_age <= settings.max_age
        nv = velocity[idx[born]]
        t_pos = np.concatenate([t_pos[alive], d_xy[born]])
        t_vel = np.concatenate([t_vel[alive], nv])
        t_label = np.concatenate([t_label[alive], d_label[born]])
        t_age = np.concatenate([t_age[alive], np.zeros(nb, dtype=np.int64)])
        t_hits = np.concatenate([t_hits[alive], np.ones(nb, dtype=np.int64)])
        t_id = np.concatenate([t_id[alive], new_id])
        t_last = np.concatenate([t_last[alive], d_xy[born]])
        t_last_time = np.concatenate([t_last_time[alive], np.full(nb, now)])
    return SceneTracks(out, next_id)
