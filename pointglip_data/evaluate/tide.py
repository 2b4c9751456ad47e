"""TIDE's error analysis (Bolya et al., "TIDE: A General Toolbox for Identifying Object Detection Errors", ECCV
2020) on arrays, equal to the reference implementation `tidecv` 1.0.1 (`TIDE().evaluate(gt, preds, mode=BOX)`).

TIDE matches at one foreground IoU t_f (0.5) and sorts every detection that is not a true positive into the first
of these that fits (t_b: the background IoU, 0.1; IoU_same / IoU_other: its largest IoU with ground truth of its own
class / of another class in the image):

    localisation (Loc)      t_b <= IoU_same <= t_f
    classification (Cls)    IoU_other >= t_f
    duplicate (Dupe)        IoU >= t_f with same-class ground truth that another detection already matched
    background (Bkg)        IoU <= t_b with every ground-truth box (or the image has none)
    both (Both)             anything else (wrong class and badly placed)
and every ground-truth box no detection matched or could be fixed into a match is missed (Miss). The dAP of a type
is the AP50 gained by fixing only its errors (Loc / Cls: the highest-scoring such detection of a ground-truth box
becomes its true positive, in its own / the box's class, the others are dropped; Dupe / Bkg / Both: dropped; Miss:
the box leaves the ground truth), max(0, fixed - original). The special errors: FalsePos, every false positive
scored below every true positive; FalseNeg, every missed box removed.

Everything here is TIDE's own definition, not COCO's (docs/evaluate.md lists the differences): a detection cap of
100 per image over all classes, ties between equal IoUs to the first box in file order, crowd regions ignoring a
detection only after matching (crowd IoU > t_f, same class), precision without an epsilon, recall points i / 100,
a class without ground truth but with detections counted as AP 0, and in a "fixed" AP the error detections sorted
before the true positives of equal score, as tidecv pushes them. Values are fractions (tidecv prints percent).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

MAIN_ERRORS: tuple[str, ...] = ("Cls", "Loc", "Both", "Dupe", "Bkg", "Miss")  # tidecv's order
SPECIAL_ERRORS: tuple[str, ...] = ("FalsePos", "FalseNeg")
ERROR_NAMES: dict[str, str] = {
    "Cls": "classification",
    "Loc": "localisation",
    "Both": "both (class and location)",
    "Dupe": "duplicate",
    "Bkg": "background",
    "Miss": "missed",
    "FalsePos": "false positives (perfect precision)",
    "FalseNeg": "false negatives (perfect recall)",
}
# Error code per detection (pred_error), in MAIN_ERRORS order; -1: a true positive or beyond the cap.
_NONE, _CLS, _LOC, _BOTH, _DUPE, _BKG = -1, 0, 1, 2, 3, 4
_RECALL_POINTS = np.array([x / 100 for x in range(101)])  # tidecv's x_range (not np.linspace)


@dataclass(frozen=True)
class TideSettings:
    """pos_threshold: TIDE's foreground IoU t_f; background_threshold: t_b; max_dets: detections per image (all
    classes together) taken in score order."""

    pos_threshold: float = 0.5
    background_threshold: float = 0.1
    max_dets: int = 100


@dataclass(frozen=True)
class TideResult:
    """ap: TIDE's own AP at pos_threshold; main / special: dAP per error type (fractions, MAIN_ERRORS /
    SPECIAL_ERRORS order); counts: how many errors of each main type."""

    settings: TideSettings
    ap: float
    main: dict[str, float]
    special: dict[str, float]
    counts: dict[str, int]

    def to_dict(self) -> dict[str, Any]:
        return {
            "pos_threshold": self.settings.pos_threshold,
            "background_threshold": self.settings.background_threshold,
            "max_dets": self.settings.max_dets,
            "ap": self.ap,
            "main": {k: {"dAP": self.main[k], "count": self.counts[k]} for k in MAIN_ERRORS},
            "special": {k: {"dAP": self.special[k]} for k in SPECIAL_ERRORS},
        }


def tide_errors(
    *,
    image_pos: np.ndarray,
    det_image: np.ndarray,
    det_class: np.ndarray,
    det_score: np.ndarray,
    det_boxes_xywh: np.ndarray,
    gt_image: np.ndarray,
    gt_class: np.ndarray,
    gt_boxes_xywh: np.ndarray,
    gt_crowd: np.ndarray,
    num_classes: int,
    settings: TideSettings = TideSettings(),
) -> TideResult:
    """TIDE's dAPs for detections and ground truth given as arrays.

    image_pos: (I,) each image's position in the ground truth's `images` list (TIDE walks images in file order).
    det_*: (N,) in results-file order; det_image / gt_image index 0..I-1; det_class / gt_class 0..K-1.
    gt_*: (G,) in annotation-file order; gt_crowd (G,) bool: crowd regions, TIDE's ignore regions.
    """
    t_f, t_b = settings.pos_threshold, settings.background_threshold
    # --- detections: per image in score order (ties: file order), cut at max_dets over all classes.
    order = np.lexsort((np.arange(det_score.size), -det_score, image_pos[det_image]))
    img_sorted = det_image[order]
    start = np.flatnonzero(np.r_[True, img_sorted[1:] != img_sorted[:-1]]) if order.size else np.zeros(0, np.int64)
    rank = np.arange(order.size) - np.repeat(start, np.diff(np.r_[start, order.size]))
    keep = rank < settings.max_dets
    d = order[keep]  # kept detections in TIDE's processing order: image file order, then score order
    d_img, d_cls, d_score, d_box = det_image[d], det_class[d], det_score[d], det_boxes_xywh[d]
    n = d.size

    regular = ~gt_crowd
    g_idx = np.flatnonzero(regular)  # TIDE's per-image gt list: non-crowd, file order
    g_img, g_cls, g_box = gt_image[g_idx], gt_class[g_idx], gt_boxes_xywh[g_idx]
    num_gt_cls = np.bincount(g_cls, minlength=num_classes)

    # --- every (detection, regular gt) pair of an image with IoU >= min(t_b, t_f) (the rest decide nothing).
    pd, pg, piou = image_pairs(d_img, d_box, g_img, g_box, min(t_b, t_f))
    same = d_cls[pd] == g_cls[pg]

    # --- greedy matching per (image, class) in score order: the largest IoU among unused boxes, first on ties.
    matched_gt = greedy_first_max(pd[same], pg[same], piou[same], d_img, d_cls, n, g_idx.size, t_f)
    tp = matched_gt >= 0
    gt_used = np.zeros(g_idx.size, bool)
    gt_used[matched_gt[tp]] = True

    # --- crowd regions: an unmatched detection inside a same-class crowd region (crowd IoU > t_f) is ignored.
    ignored = np.zeros(n, bool)
    c_idx = np.flatnonzero(gt_crowd)
    if c_idx.size and n:
        cd, cg, ciou = image_pairs(d_img, d_box, gt_image[c_idx], gt_boxes_xywh[c_idx], t_f, crowd=True)
        hit = (ciou > t_f) & (d_cls[cd] == gt_class[c_idx][cg]) & ~tp[cd]
        ignored[cd[hit]] = True

    # --- each non-true-positive's error type, with its target box for Loc / Cls (first index of the max IoU).
    by_det = np.lexsort((pg, -piou, pd))  # each detection's pairs, best IoU first (first box on ties)
    max_same, arg_same = _row_max_first(pd, pg, piou, by_det[same[by_det]], n)
    max_other, arg_other = _row_max_first(pd, pg, piou, by_det[~same[by_det]], n)
    used_pair = same & gt_used[pg]
    max_used, _ = _row_max_first(pd, pg, piou, by_det[used_pair[by_det]], n)
    max_any = np.maximum(max_same, max_other)
    image_has_gt = np.bincount(g_img, minlength=image_pos.size)[d_img] > 0
    error = np.full(n, _NONE, np.int64)
    todo = ~tp
    for code, hit in (
        (_BKG, ~image_has_gt),
        (_LOC, (max_same >= t_b) & (max_same <= t_f)),
        (_CLS, max_other >= t_f),
        (_DUPE, max_used >= t_f),
        (_BKG, max_any <= t_b),
        (_BOTH, np.ones(n, bool)),
    ):
        now = todo & hit
        error[now] = code
        todo &= ~hit
    target = np.where(error == _LOC, arg_same, np.where(error == _CLS, arg_other, -1))

    # --- BestGTMatch: a Loc / Cls error on a still unmatched box competes for it; the highest score wins (ties:
    # the first in processing order); on a matched box it is suppressed. A box some error could fix is not missed.
    fixable = (target >= 0) & ~gt_used[np.maximum(target, 0)]
    cand = np.flatnonzero(fixable)
    winner = np.zeros(n, bool)
    if cand.size:
        by = np.lexsort((cand, -d_score[cand], target[cand]))
        first = np.r_[True, target[cand][by][1:] != target[cand][by][:-1]]
        winner[cand[by][first]] = True
    usable = np.zeros(g_idx.size, bool)
    usable[target[cand]] = True
    missed = ~gt_used & ~usable
    counts = {name: int((error == code).sum()) for code, name in enumerate(MAIN_ERRORS[:5])}
    counts["Miss"] = int(missed.sum())

    # --- the AP data: points (class, score, is_tp, is_error) in processing order.
    pushed = ~ignored  # TIDE pushes true positives and unignored false positives
    fn_cls = np.bincount(g_cls[~gt_used], minlength=num_classes)
    missed_cls = np.bincount(g_cls[missed], minlength=num_classes)
    # tidecv sorts each class's points by descending score, stably over the order it pushed them: the original run
    # in processing order; a "fixed" run the error detections first, then the true positives. Both orders are the
    # same for every configuration, so each is sorted once; a configuration selects and relabels points in it.
    proc = np.arange(n)
    original_order = np.lexsort((proc, -d_score))
    fixed_order = np.lexsort((proc, tp, -d_score))
    cls_key = np.int16 if num_classes < (1 << 15) else np.int32
    new_cls = np.where(error == _CLS, g_cls[np.maximum(target, 0)], d_cls)
    is_fixable = winner & ((error == _LOC) | (error == _CLS))
    err = error >= 0

    def mean_ap(sel: np.ndarray, cls: np.ndarray, is_tp: np.ndarray, gt: np.ndarray) -> float:
        """get_mAP on the points `sel` (in sorted order) with their classes and flags given per detection."""
        c = cls[sel]
        by_class = np.argsort(c.astype(cls_key), kind="stable")  # radix sort: keeps the score order in a class
        return _mean_ap(c[by_class], is_tp[sel][by_class], gt, original_classes, num_classes)

    def fixed_ap(
        fix: np.ndarray | None, *, gt_delta: np.ndarray | None = None, perfect_precision: bool = False
    ) -> float:
        """tidecv's fix_errors: the error detections (fixed where `fix`, else as they were) and every true positive;
        gt_delta: per-class change of the ground-truth count; perfect_precision: every true positive scored 1 and
        every false positive 0 (FalsePositiveError's transform)."""
        fixing = err & (np.zeros(n, bool) if fix is None else fix)
        becomes_tp = fixing & is_fixable
        present = (err & ~fixing & pushed) | becomes_tp | tp
        sel = fixed_order[present[fixed_order]]
        is_tp = tp | becomes_tp
        if perfect_precision:
            sel = sel[np.argsort(~is_tp[sel], kind="stable")]
        cls = np.where(becomes_tp, new_cls, d_cls)
        return mean_ap(sel, cls, is_tp, num_gt_cls + (0 if gt_delta is None else gt_delta))

    # The original AP: every pushed point, in processing order.
    o_present = pushed & (tp | err)
    original_classes = np.unique(np.r_[d_cls[o_present], np.flatnonzero(num_gt_cls)])
    ap = mean_ap(original_order[o_present[original_order]], d_cls, tp, num_gt_cls)

    main: dict[str, float] = {}
    for code, name in enumerate(MAIN_ERRORS[:5]):
        main[name] = max(fixed_ap(error == code) - ap, 0.0)
    main["Miss"] = max(fixed_ap(None, gt_delta=-missed_cls) - ap, 0.0)
    special = {
        "FalsePos": fixed_ap(None, perfect_precision=True) - ap,
        "FalseNeg": fixed_ap(None, gt_delta=-fn_cls) - ap,
    }
    return TideResult(settings=settings, ap=ap, main=main, special=special, counts=counts)


def _mean_ap(cls_s: np.ndarray, tp_s: np.ndarray, num_gt: np.ndarray, known: np.ndarray, num_classes: int) -> float:
    """tidecv's ClassedAPDataObject.get_mAP: the mean of per-class AP over the classes holding a point and the
    `known` ones (those the original run created) whose ground-truth count is not 0. cls_s / tp_s: the points
    grouped by class, each class's in tidecv's sorted order."""
    counts = np.bincount(cls_s, minlength=num_classes)
    bounds = np.r_[0, np.cumsum(counts)]
    classes = set(np.flatnonzero(counts).tolist()) | {int(k) for k in known if num_gt[k] != 0}
    aps = [_class_ap(tp_s[bounds[k] : bounds[k + 1]], int(num_gt[k])) for k in sorted(classes)]
    return float(sum(aps) / len(aps)) / 100.0 if aps else 0.0


def _class_ap(tp: np.ndarray, num_gt: int) -> float:
    """tidecv's APDataObject.get_ap (percent) on one class's points sorted by descending score."""
    if num_gt == 0:
        return 0.0
    if tp.size == 0:
        return 0.0
    num_true = np.cumsum(tp)
    num_false = np.cumsum(~tp)
    precision = num_true / (num_true + num_false)
    precision = np.maximum.accumulate(precision[::-1])[::-1]
    recall = num_true / num_gt
    idx = np.searchsorted(recall, _RECALL_POINTS, side="left")
    y = np.where(idx < precision.size, precision[np.minimum(idx, precision.size - 1)], 0.0)
    total = 0.0
    for v in y.tolist():  # tidecv's sum(y_range): Python's left-to-right float sum
        total += v
    return total / len(y) * 100


def image_pairs(
    d_img: np.ndarray,
    d_box: np.ndarray,
    g_img: np.ndarray,
    g_box: np.ndarray,
    min_iou: float,
    *,
    crowd: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(det, gt, IoU) for every detection and box of the same image with IoU >= min_iou (crowd: IoU = the share of
    the detection inside the box). d_img (N,), g_img (G,) image indices; the gt indices are into g_img.

    A compiled loop (kernels.py, numba, cached): the pairs of all classes are ~10x the evaluator's same-class ones,
    and numpy's temporaries made them most of --analyze's time."""
    from pointglip_data.evaluate.kernels import image_pair_iou  # numba: imported by --analyze only

    g_order = np.argsort(g_img, kind="stable")
    g_sorted = g_img[g_order]
    first = np.searchsorted(g_sorted, d_img, side="left")
    count = np.searchsorted(g_sorted, d_img, side="right") - first
    return image_pair_iou(
        np.ascontiguousarray(d_box, np.float64),
        first.astype(np.int64),
        count.astype(np.int64),
        g_order.astype(np.int64),
        np.ascontiguousarray(g_box, np.float64),
        float(min_iou),
        bool(crowd),
    )


def _row_max_first(
    pd: np.ndarray, pg: np.ndarray, piou: np.ndarray, o: np.ndarray, n: int
) -> tuple[np.ndarray, np.ndarray]:
    """Per detection: the largest IoU over the pairs `o` (indices sorted by detection, then descending IoU, then
    box) and the first box (file order) reaching it; 0 and -1 for a detection without pairs."""
    best = np.zeros(n)
    arg = np.full(n, -1, np.int64)
    if o.size:
        first = np.r_[True, pd[o][1:] != pd[o][:-1]]
        best[pd[o][first]] = piou[o][first]
        arg[pd[o][first]] = pg[o][first]
    return best, arg


def greedy_first_max(
    pd: np.ndarray,
    pg: np.ndarray,
    piou: np.ndarray,
    d_img: np.ndarray,
    d_cls: np.ndarray,
    n: int,
    num_gt: int,
    threshold: float,
) -> np.ndarray:
    """(n,) matched gt per detection (-1: none), TIDE's greedy: detections in processing order within each
    (image, class) take the unused same-class box of largest IoU (the first on ties) when it is >= threshold.

    Groups never share a box, so the r-th detection of every group is matched in one step."""
    matched = np.full(n, -1, np.int64)
    ok = piou >= threshold
    pd, pg, piou = pd[ok], pg[ok], piou[ok]
    if pd.size == 0:
        return matched
    group = d_img * (int(d_cls.max()) + 1) + d_cls
    g_order = np.argsort(group, kind="stable")  # processing order is kept within each group
    gs = group[g_order]
    starts = np.flatnonzero(np.r_[True, gs[1:] != gs[:-1]])
    step = np.empty(n, np.int64)
    step[g_order] = np.arange(n) - np.repeat(starts, np.diff(np.r_[starts, n]))
    o = np.lexsort((pg, -piou, pd, step[pd]))
    pd, pg = pd[o], pg[o]
    bounds = np.searchsorted(step[pd], np.arange(int(step[pd].max()) + 2))
    taken = np.zeros(num_gt, bool)
    for lo, hi in zip(bounds[:-1], bounds[1:]):
        if lo == hi:
            continue
        sd, sg = pd[lo:hi], pg[lo:hi]
        free = ~taken[sg]
        sd, sg = sd[free], sg[free]
        if sd.size == 0:
            continue
        first = np.r_[True, sd[1:] != sd[:-1]]
        matched[sd[first]] = sg[first]
        taken[sg[first]] = True
    return matched
