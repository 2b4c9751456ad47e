"""Track-refined detections: each tracked box's velocity, score and (when it moves) heading from its track.

`refine_arrays` works on one results file's boxes with their track numbers: along each track (its boxes in time
order) the velocity is the centred difference of the centres (one-sided at the ends), averaged with its neighbours'
(a 3-box moving average); the score is the mean of the track's scores blended with the box's own
(`score_blend`); a box whose refined speed is at least `heading_speed` gets the heading of its motion (yaw of the
velocity, the box's tilt dropped as the lift's boxes have none). Boxes of one-box tracks, and boxes without a track
(the non-tracking classes), keep their values.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class RefineSettings:
    """score_blend: weight of the track's mean score (0 keeps the box's score, 1, the default, gives every box of a
    track its mean: a box on a long consistent track is more likely real than its lone score says);
    heading_speed: m/s above which a box's heading is set from its track's motion (2: below it, the centre noise of
    a lifted box, ~0.3 m over 0.5 s, dominates the direction). Both chosen on synthetic train (docs/tracking.md)."""

    score_blend: float = 1.0
    heading_speed: float = 2.0


DEFAULT_REFINE = RefineSettings()


def refine_arrays(
    track: np.ndarray,
    time_s: np.ndarray,
    centre: np.ndarray,
    velocity: np.ndarray,
    score: np.ndarray,
    rotation: np.ndarray,
    settings: RefineSettings = DEFAULT_REFINE,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(velocity (N, 2), score (N,), rotation (N, 4)) refined along tracks.

    track (N,) int64 (-1: none, ids unique across scenes); time_s (N,) seconds of each box's keyframe; centre (N, 3)
    global; velocity (N, 2) global m/s; rotation (N, 4) (w, x, y, z)."""
    vel, sc, rot = velocity.copy(), score.copy(), rotation.copy()
    idx = np.flatnonzero(track >= 0)
    if not len(idx):
        return vel, sc, rot
    idx = idx[np.lexsort((time_s[idx], track[idx]))]
    t, tm, xy = track[idx], time_s[idx], centre[idx, :2]
    n = len(idx)
    start = np.r_[True, t[1:] != t[:-1]]
    end = np.r_[t[1:] != t[:-1], True]
    prev = np.where(start, np.arange(n), np.arange(n) - 1)
    nxt = np.where(end, np.arange(n), np.arange(n) + 1)
    dt = tm[nxt] - tm[prev]
    single = start & end
    with np.errstate(divide="ignore", invalid="ignore"):
        v = (xy[nxt] - xy[prev]) / dt[:, None]
    v[single] = velocity[idx[single]]
    smooth = (v[prev] + v + v[nxt]) / 3.0
    smooth[single] = v[single]
    vel[idx] = smooth
    seg = np.cumsum(start) - 1
    means = np.bincount(seg, weights=score[idx]) / np.bincount(seg)
    sc[idx] = (1 - settings.score_blend) * score[idx] + settings.score_blend * means[seg]
    speed = np.hypot(smooth[:, 0], smooth[:, 1])
    moving = (speed >= settings.heading_speed) & ~single
    yaw = np.arctan2(smooth[moving, 1], smooth[moving, 0])
    rot[idx[moving]] = np.c_[np.cos(yaw / 2), np.zeros((len(yaw), 2)), np.sin(yaw / 2)]
    return vel, sc, rot
