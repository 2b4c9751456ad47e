"""COCOeval.accumulate on arrays: precision/recall per (IoU, recall point, category, area range, max_dets).

Shapes and values follow pycocotools: precision (T, R, K, A, M) and scores (T, R, K, A, M), recall (T, K, A, M),
-1 where a category has no counted ground truth. All categories, IoU thresholds and recall points are handled in one
pass per (area range, max_dets) instead of pycocotools' Python loops; the arithmetic is the same operation for
operation (cumulative counts, tp / (tp + fp + eps), the running maximum from the right, a left search of the recall
points), so the arrays are bit-identical.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pointglip_data.evaluate.matching import FALSE_POSITIVE, TRUE_POSITIVE

_EPS = np.spacing(1)  # pycocotools' denominator guard


@dataclass(frozen=True, eq=False)
class Accumulated:
    """precision, scores: (T, R, K, A, M) float64; recall: (T, K, A, M) float64; -1 marks "no ground truth"."""

    precision: np.ndarray
    recall: np.ndarray
    scores: np.ndarray


def accumulate(
    state: np.ndarray,
    det_category: np.ndarray,
    det_image: np.ndarray,
    det_rank: np.ndarray,
    det_score: np.ndarray,
    num_regular_gt: np.ndarray,
    recall_thresholds: np.ndarray,
    max_dets: tuple[int, ...],
) -> Accumulated:
    """Precision/recall arrays from per-detection states.

    state: (A, T, D) int8 from `match_detections`; det_category (D,) in 0..K-1; det_image (D,) index in sorted image
    ids; det_rank (D,) rank within its (image, category); det_score (D,). num_regular_gt: (K, A) counted ground truth
    per category and area range. recall_thresholds: (R,) increasing. max_dets: (M,) sorted.
    """
    num_areas, num_iou, _ = state.shape
    num_cats = num_regular_gt.shape[0]
    shape = (num_iou, recall_thresholds.size, num_cats, num_areas, len(max_dets))
    precision = -np.ones(shape)
    scores = -np.ones(shape)
    recall = -np.ones((num_iou, num_cats, num_areas, len(max_dets)))
    # pycocotools concatenates images in id order, each image's detections in score order, then sorts by score with
    # a stable sort: ties go by (image, rank in image).
    order = np.lexsort((det_rank, det_image, -det_score, det_category))
    state = state[:, :, order]
    rank = det_rank[order]
    for m, max_det in enumerate(max_dets):
        # Only each image's top max_det detections (per category) take part, in the same relative order.
        kept = rank < max_det
        sel = None if kept.all() else np.flatnonzero(kept)
        dets = order if sel is None else order[sel]
        category, score = det_category[dets], det_score[dets]
        for a in range(num_areas):
            st = state[a] if sel is None else state[a][:, sel]
            npig = num_regular_gt[:, a]
            has_gt = npig > 0
            q, ss, rc = _precision_at_recall_points(
                st == TRUE_POSITIVE, st == FALSE_POSITIVE, category, score, npig, recall_thresholds, num_cats
            )
            precision[:, :, has_gt, a, m] = q[:, :, has_gt]
            scores[:, :, has_gt, a, m] = ss[:, :, has_gt]
            recall[:, has_gt, a, m] = rc[:, has_gt]
    return Accumulated(precision=precision, recall=recall, scores=scores)


def _precision_at_recall_points(
    tp: np.ndarray,
    fp: np.ndarray,
    category: np.ndarray,
    score: np.ndarray,
    npig: np.ndarray,
    recall_thresholds: np.ndarray,
    num_cats: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Precision and score at each recall point, and the final recall, per IoU threshold and category.

    tp, fp: (T, N) bool; category, score: (N,); the N detections sorted by (category, -score, image, rank). Returns q (T, R, K), ss (T, R, K), rc (T, K); entries of categories with
    npig == 0 are meaningless (the caller leaves them -1).

    pycocotools takes, at recall point r, the running maximum from the right of tp / (tp + fp + eps) at the first
    position whose recall reaches r. Between true positives the precision only falls, so that maximum is always
    reached at a true positive: the work is over true positives (at most one per ground truth), not detections.
    """
    num_iou, _ = tp.shape
    num_rec = recall_thresholds.size
    counts = np.bincount(category, minlength=num_cats)  # detections per category: contiguous runs
    seg_start = np.cumsum(counts) - counts
    fp_before_pos = np.zeros((num_iou, tp.shape[1] + 1), dtype=np.int32)  # false positives before each position
    np.cumsum(fp, axis=1, dtype=np.int32, out=fp_before_pos[:, 1:])
    ev_t, ev_pos = np.divmod(np.flatnonzero(tp), tp.shape[1])  # every true positive, by (t, position)
    ev_cat = category[ev_pos]
    ev_run = ev_t * num_cats + ev_cat
    run_count = np.bincount(ev_run, minlength=num_iou * num_cats)
    run_start = np.cumsum(run_count) - run_count
    j = np.arange(ev_run.size) - run_start[ev_run] + 1  # the event is the j-th true positive of its run
    fp_before = fp_before_pos[ev_t, ev_pos] - fp_before_pos[ev_t, seg_start[ev_cat]]
    pr = j / (fp_before + j + _EPS)  # the same operations as pycocotools: tp / (fp + tp + eps)

    safe_npig = np.maximum(npig, 1)
    tp_total = run_count.reshape(num_iou, num_cats)
    rc = tp_total / safe_npig
    # Recall tp/npig reaches point r at the need[k, r]-th true positive (need 0: the first detection).
    need = _min_tp_for_recall(safe_npig, recall_thresholds).T[None, :, :]  # (1, R, K)
    run_start_tk = run_start.reshape(num_iou, 1, num_cats)
    run_count_tk = run_count.reshape(num_iou, 1, num_cats)
    in_range = need <= run_count_tk
    first_event = run_start_tk + np.maximum(need, 1) - 1
    run_end = run_start_tk + run_count_tk

    q = np.zeros((num_iou, num_rec, num_cats))
    ss = np.zeros((num_iou, num_rec, num_cats))
    if ev_run.size:
        # Envelope = max over events from first_event to the run's end: block maxima between consecutive first
        # events, then a running max over the blocks from the right.
        live = (run_count > 0).reshape(num_iou, num_cats)
        bounds = np.where(in_range, first_event, run_end)
        bounds = np.concatenate([bounds, run_end], axis=1).transpose(0, 2, 1)[live]  # (runs, R + 1)
        flat = np.concatenate([pr, [-np.inf]])
        blocks = np.maximum.reduceat(flat, bounds.ravel()).reshape(bounds.shape)[:, :num_rec]
        live_in_range = in_range.transpose(0, 2, 1)[live]
        blocks = np.where(live_in_range, blocks, -np.inf)
        envelope = np.maximum.accumulate(blocks[:, ::-1], axis=1)[:, ::-1]
        ev_score = np.concatenate([score[ev_pos], [0.0]])
        q.transpose(0, 2, 1)[live] = np.where(live_in_range, envelope, 0.0)
        ss.transpose(0, 2, 1)[live] = np.where(live_in_range, ev_score[bounds[:, :num_rec]], 0.0)
    # Recall point 0 (need 0) sits at the category's first detection, true positive or not.
    at_first = (need == 0) & (counts > 0)[None, None, :]
    first_score = score[np.minimum(seg_start, max(score.size - 1, 0))] if score.size else seg_start * 0.0
    ss = np.where(at_first, first_score[None, None, :], ss)
    return q, ss, rc


def _min_tp_for_recall(npig: np.ndarray, recall_thresholds: np.ndarray) -> np.ndarray:
    """(K, R) int64: the least tp in 0..npig with tp / npig >= r (float division, as pycocotools computes recall)."""
    npig_f = npig.astype(np.float64)[:, None]
    guess = np.floor(recall_thresholds[None, :] * npig_f).astype(np.int64) - 1
    need = np.maximum(guess, 0)
    # The guess is within two of the answer; step up while the recall at `need` is still short of the point.
    for _ in range(4):
        short = need / npig_f < recall_thresholds[None, :]
        need = need + short
    return need
