"""Operating points: TP / FP / FN at the score threshold that maximises F1 (per category and over all of them).

A fixed count threshold (0.5) says little about a detector whose scores live elsewhere; the F1-maximising cut is
the best any single threshold can do, so both are reported. Cuts are only taken between distinct scores: a
threshold keeps every detection with score >= it, ties included.
"""

from __future__ import annotations

import numpy as np

from pointglip_data.evaluate.report import Counts, OperatingPoint


def best_f1_point(scores: np.ndarray, is_tp: np.ndarray, is_fp: np.ndarray, num_gt: int) -> OperatingPoint:
    """The F1-maximising threshold of one pool of detections.

    scores: (D,) float; is_tp, is_fp: (D,) bool (a detection can be neither: ignored, as a crowd match);
    num_gt: counted ground truth of the pool. Ties of F1 go to the higher threshold (fewer detections).
    """
    if scores.size == 0 or not is_tp.any():
        return OperatingPoint(None, Counts.of(0, 0, int(num_gt)))
    order = np.argsort(-scores, kind="stable")
    s = scores[order]
    tp = np.cumsum(is_tp[order])
    fp = np.cumsum(is_fp[order])
    last = np.r_[np.flatnonzero(s[1:] != s[:-1]), s.size - 1]  # last detection of each run of equal scores
    tp, fp = tp[last], fp[last]
    f1 = 2 * tp / np.maximum(tp + fp + num_gt, 1)  # 2TP / (2TP + FP + FN), FN = G - TP
    best = int(np.argmax(f1))
    return OperatingPoint(float(s[last[best]]), Counts.of(int(tp[best]), int(fp[best]), int(num_gt - tp[best])))


def best_f1_points(
    scores: np.ndarray, is_tp: np.ndarray, is_fp: np.ndarray, category: np.ndarray, num_gt: np.ndarray
) -> tuple[OperatingPoint, list[OperatingPoint]]:
    """(over all categories with one threshold, [per category with its own]).

    scores, is_tp, is_fp: (D,) as `best_f1_point`; category: (D,) int in 0..K-1; num_gt: (K,) counted ground truth.
    """
    per_class = [
        best_f1_point(scores[category == k], is_tp[category == k], is_fp[category == k], int(num_gt[k]))
        for k in range(num_gt.size)
    ]
    return best_f1_point(scores, is_tp, is_fp, int(num_gt.sum())), per_class
