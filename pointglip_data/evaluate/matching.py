"""COCO's greedy matching, vectorised across every image, category, area range and IoU threshold at once.

pycocotools matches one (image, category) at a time: detections in score order each take the best still-free ground
truth with IoU >= t, preferring ground truth that is not ignored, taking the last of equal IoUs, and letting a crowd
region absorb any number of detections. Within one (image, category) a detection's choice depends only on the
detections ranked before it, and different (image, category) groups never interact, so the r-th detection of every
group can be matched in the same step: the loop runs over ranks (at most max(max_dets) steps), not over images.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pointglip_data.evaluate.iou import paired_iou_xywh

# Detection states per (area range, IoU threshold).
IGNORED, TRUE_POSITIVE, FALSE_POSITIVE = np.int8(0), np.int8(1), np.int8(2)

_PAIR_CHUNK = 1 << 22  # candidate (detection, ground truth) pairs whose IoU is computed at once
_PRIORITY_BASE = np.int32(1) << 30  # > any group's number of ground truths


@dataclass(frozen=True, eq=False)
class GroupedDetections:
    """Detections ranked within their (category, image) group and cut at the largest max_dets.

    det: (D,) int64 indices into the caller's detection arrays, sorted by (category, image, -score, input order);
    rank: (D,) int64 position within the group (0 = highest score); group: (D,) int64 = category * I + image.
    """

    det: np.ndarray
    rank: np.ndarray
    group: np.ndarray


def group_detections(
    image_index: np.ndarray, category_index: np.ndarray, scores: np.ndarray, num_images: int, max_det: int
) -> GroupedDetections:
    """Rank detections per (category, image) by score with a stable sort (ties keep input order) and keep `max_det`.

    image_index, category_index, scores: (N,) in input order.
    """
    group = category_index.astype(np.int64) * num_images + image_index
    order = np.lexsort((-scores, group))
    group_sorted = group[order]
    rank = _rank_within_runs(group_sorted)
    keep = rank < max_det
    return GroupedDetections(det=order[keep], rank=rank[keep], group=group_sorted[keep])


def match_detections(
    dets: GroupedDetections,
    det_boxes_xywh: np.ndarray,
    gt_group: np.ndarray,
    gt_boxes_xywh: np.ndarray,
    gt_iscrowd: np.ndarray,
    gt_regular: np.ndarray,
    gt_matchable_id: np.ndarray,
    det_outside_area: np.ndarray,
    iou_thresholds: np.ndarray,
    *,
    matched_out: np.ndarray | None = None,
    matched_at: tuple[int, int] = (0, 0),
) -> np.ndarray:
    """(A, T, D) int8 state of every grouped detection: IGNORED, TRUE_POSITIVE or FALSE_POSITIVE.

    det_boxes_xywh: (D, 4) boxes of `dets` (in its order). gt_group: (G,) int64 sorted ascending, ground truth of a
    group in file order. gt_boxes_xywh: (G, 4); gt_iscrowd: (G,) bool; gt_regular: (A, G) bool, True where the ground
    truth counts (not crowd, area inside range a); gt_matchable_id: (G,) bool, False for annotation id 0 (pycocotools
    records a match by annotation id and reads id 0 as no match). det_outside_area: (A, D) bool, the detection's own
    box area outside range a (an unmatched one is then ignored). iou_thresholds: (T,) float64.
    matched_out: optional (D,) int64, set where a detection is a true positive at (area, threshold) `matched_at`
    to the index of the ground truth it matched (the caller fills it with -1), for the error analysis.
    """
    num_areas = det_outside_area.shape[0]
    thresholds = np.minimum(iou_thresholds, 1 - 1e-10)  # as pycocotools: a perfect match still needs IoU >= 1-1e-10
    unmatched = np.where(det_outside_area, IGNORED, FALSE_POSITIVE)
    state = np.repeat(unmatched[:, None, :], len(thresholds), axis=1)
    pair_det, pair_gt, pair_iou = _candidate_pairs(
        dets, det_boxes_xywh, gt_group, gt_boxes_xywh, gt_iscrowd, float(thresholds.min())
    )
    if pair_det.size == 0:
        return state
    # Process rank by rank; inside a detection's run of pairs, order by (IoU, file position) so that the run's last
    # valid pair is pycocotools' pick (the best IoU, the later of equal ones).
    order = np.lexsort((pair_gt, pair_iou, pair_det, dets.rank[pair_det]))
    pair_det, pair_gt, pair_iou = pair_det[order], pair_gt[order], pair_iou[order]
    run_start = np.flatnonzero(np.r_[True, pair_det[1:] != pair_det[:-1]])  # one run of pairs per detection
    run_bounds = np.r_[run_start, pair_det.size]
    priority = (np.arange(pair_det.size) - np.repeat(run_start, np.diff(run_bounds)) + 1).astype(np.int32)
    regular_key = gt_regular.astype(np.int32) * _PRIORITY_BASE  # (A, G): counted ground truth outranks ignored
    rank_bounds = np.searchsorted(dets.rank[pair_det[run_start]], np.arange(dets.rank.max() + 2))

    taken = np.zeros((num_areas, len(thresholds), gt_group.size), dtype=bool)
    for first_run, end_run in zip(rank_bounds[:-1], rank_bounds[1:]):
        if first_run == end_run:
            continue
        runs = run_start[first_run:end_run]
        lo, hi = run_bounds[first_run], run_bounds[end_run]
        g = pair_gt[lo:hi]
        valid = ~taken[:, :, g] & (pair_iou[lo:hi] >= thresholds[:, None])  # (A, T, P)
        key = np.where(valid, (priority[lo:hi] + regular_key[:, g])[:, None, :], np.int32(0))
        best = np.maximum.reduceat(key, runs - lo, axis=2)  # (A, T, runs)
        a_i, t_i, run_i = np.nonzero(best)
        chosen = best[a_i, t_i, run_i]
        pair = runs[run_i] + (chosen % _PRIORITY_BASE) - 1
        gt_chosen = pair_gt[pair]
        det_i = pair_det[pair]
        single = ~gt_iscrowd[gt_chosen]  # a crowd region absorbs any number of detections: never taken
        taken[a_i[single], t_i[single], gt_chosen[single]] = True
        regular = chosen >= _PRIORITY_BASE
        state[a_i, t_i, det_i] = np.where(
            regular, np.where(gt_matchable_id[gt_chosen], TRUE_POSITIVE, unmatched[a_i, det_i]), IGNORED
        )
        if matched_out is not None:
            at = (a_i == matched_at[0]) & (t_i == matched_at[1]) & regular & gt_matchable_id[gt_chosen]
            matched_out[det_i[at]] = gt_chosen[at]
    return state


def _candidate_pairs(
    dets: GroupedDetections,
    det_boxes_xywh: np.ndarray,
    gt_group: np.ndarray,
    gt_boxes_xywh: np.ndarray,
    gt_iscrowd: np.ndarray,
    min_threshold: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every (detection, ground truth) pair of the same group with IoU >= min_threshold (the only ones that can match).

    Returns pair_det (P,) indices into `dets`, pair_gt (P,) indices into the ground truth, pair_iou (P,) float64.
    """
    first = np.searchsorted(gt_group, dets.group, side="left")
    count = np.searchsorted(gt_group, dets.group, side="right") - first
    cum = np.cumsum(count)
    out_det, out_gt, out_iou = [], [], []
    start = 0
    while start < count.size:
        # A chunk of whole detections holding about _PAIR_CHUNK pairs (at least one detection).
        base = cum[start - 1] if start else 0
        stop = max(int(np.searchsorted(cum, base + _PAIR_CHUNK, side="right")), start + 1)
        c = count[start:stop]
        det = np.repeat(np.arange(start, stop), c)
        offsets = np.arange(det.size) - np.repeat(np.cumsum(c) - c, c)
        gt = np.repeat(first[start:stop], c) + offsets
        iou = paired_iou_xywh(det_boxes_xywh[det], gt_boxes_xywh[gt], gt_iscrowd[gt])
        keep = iou >= min_threshold
        out_det.append(det[keep])
        out_gt.append(gt[keep])
        out_iou.append(iou[keep])
        start = stop
    if not out_det:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.float64)
    return np.concatenate(out_det), np.concatenate(out_gt), np.concatenate(out_iou)


def _rank_within_runs(sorted_keys: np.ndarray) -> np.ndarray:
    """(N,) int64 position of each element within its run of equal values in `sorted_keys`."""
    n = sorted_keys.size
    if n == 0:
        return np.zeros(0, np.int64)
    start = np.flatnonzero(np.r_[True, sorted_keys[1:] != sorted_keys[:-1]])
    return np.arange(n, dtype=np.int64) - np.repeat(start, np.diff(np.r_[start, n]))
