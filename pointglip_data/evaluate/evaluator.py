"""`evaluate(gt, detections)`: COCO bbox mAP identical to pycocotools' COCOeval, plus TP/FP/FN counts."""

from __future__ import annotations

import dataclasses
import os
import time
import warnings
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from pointglip_data.errors import PointglipWarning, UsageError
from pointglip_data.evaluate.accumulate import accumulate
from pointglip_data.evaluate.coco import CocoDetections, CocoGroundTruth, load_detections, load_ground_truth
from pointglip_data.evaluate.matching import FALSE_POSITIVE, TRUE_POSITIVE, group_detections, match_detections
from pointglip_data.evaluate.operating import best_f1_points
from pointglip_data.evaluate.provenance import inputs_provenance
from pointglip_data.evaluate.report import CategoryResult, Counts, EvalReport
from pointglip_data.evaluate.settings import (
    COCO_AREA_RANGES,
    COCO_IOU_THRESHOLDS,
    COCO_MAX_DETS,
    COCO_RECALL_THRESHOLDS,
    EvalSettings,
)
from pointglip_data.evaluate.summary import summary_stats

if TYPE_CHECKING:
    from pointglip_data.evaluate.analysis import Analysis, AnalysisSettings
    from pointglip_data.evaluate.bootstrap import BootstrapSettings
    from pointglip_data.evaluate.slices import SliceResult

# The error analysis and the bootstrap (analysis.py, tide.py, bootstrap.py and their numba kernels) are imported
# where they are used, only when asked for: a plain evaluation's start-up does not pay for them (issue 29).


def evaluate(
    gt: Any,
    detections: Any,
    *,
    iou_thresholds: Sequence[float] = COCO_IOU_THRESHOLDS,
    max_dets: Sequence[int] = COCO_MAX_DETS,
    area_ranges: Sequence[tuple[str, float, float]] = COCO_AREA_RANGES,
    recall_thresholds: Sequence[float] = COCO_RECALL_THRESHOLDS,
    categories: Sequence[int | str] | None = None,
    score_threshold: float = 0.5,
    count_iou: float = 0.5,
    skip_invalid: bool = False,
    allow_empty: bool = False,
    analyze: bool | AnalysisSettings = False,
    bootstrap: int | BootstrapSettings | None = None,
    seed: int = 0,
    slice_by: Sequence[str] | None = None,
) -> EvalReport:
    """Score COCO detections against COCO ground truth exactly as pycocotools' COCOeval (iouType "bbox") does.

    gt: a COCO file path, a COCO dict, a pycocotools COCO object or a `CocoGroundTruth` (load once with
    `load_ground_truth` to reuse across calls). detections: a results file path, a results list, a dict of columns
    {image_id, category_id, bbox, score}, an (N, 7) array, or `CocoDetections`. categories: ids or names of the
    ground-truth categories to evaluate (None: all). skip_invalid: drop malformed results (counted in the report)
    instead of raising CocoFormatError; allow_empty: accept no detections (every AP is then 0). analyze: also
    compute the error analysis (`report.analysis`: TIDE's error types, the confusion matrix, per-image counts);
    an `AnalysisSettings` sets its thresholds. bootstrap: N replicates (or `BootstrapSettings`) of percentile
    intervals over images for AP, AP50, AP75 and each class's AP (`report.bootstrap`), drawn with `seed`.
    slice_by: image fields (keys of the ground truth's `images[]`, e.g. convert's `camera`): the 12 statistics on
    each value's images (`report.slices`; gt must then be a path or a COCO dict).
    """
    settings_args: dict[str, Any] = dict(
        iou_thresholds=tuple(iou_thresholds),
        recall_thresholds=tuple(recall_thresholds),
        max_dets=tuple(max_dets),
        area_ranges=tuple(area_ranges),
        score_threshold=score_threshold,
        count_iou=count_iou,
    )
    EvalSettings(**settings_args)  # fail on bad settings before reading any file
    boot = None
    if bootstrap is not None:
        from pointglip_data.evaluate.bootstrap import BootstrapSettings

        boot = bootstrap if isinstance(bootstrap, BootstrapSettings) else BootstrapSettings(bootstrap, seed=seed)
    started = time.perf_counter()
    truth = load_ground_truth(gt)
    dets = load_detections(detections, truth, skip_invalid=skip_invalid, allow_empty=allow_empty)
    category_ids = None if categories is None else resolve_categories(truth, categories)
    settings = EvalSettings(**settings_args, category_ids=category_ids)
    analysis = None
    if analyze is not False:
        from pointglip_data.evaluate.analysis import AnalysisSettings

        analysis = AnalysisSettings() if analyze is True else analyze
    slice_values = None
    if slice_by:
        from pointglip_data.evaluate.slices import image_field_values

        slice_values = image_field_values(gt, truth.image_ids, tuple(slice_by))
    report = evaluate_arrays(
        truth, dets, settings, started=started, analysis=analysis, bootstrap=boot, slices=slice_values
    )
    gt_file, results_file = (x if isinstance(x, (str, os.PathLike)) else None for x in (gt, detections))
    if gt_file is None and results_file is None:
        return report
    provenance, notes = inputs_provenance(gt_file, results_file)
    for note in notes:
        warnings.warn(note, PointglipWarning, stacklevel=2)
    return dataclasses.replace(report, provenance=provenance)


def resolve_categories(truth: CocoGroundTruth, categories: Sequence[int | str]) -> tuple[int, ...]:
    """Ground-truth category ids for a list of ids or names (as `--categories car,truck` or `1,3` gives them)."""
    by_name = {name: int(cid) for cid, name in zip(truth.category_ids, truth.category_names)}
    known = set(int(c) for c in truth.category_ids)
    ids = []
    for c in categories:
        if isinstance(c, str) and c.strip() in by_name:
            ids.append(by_name[c.strip()])
            continue
        try:
            cid = int(c)
        except (TypeError, ValueError):
            cid = None
        if cid is None or cid not in known or isinstance(c, bool):
            names = ", ".join(f"{name} ({cid})" for name, cid in by_name.items())
            raise UsageError(f"unknown category {c!r}: {truth.source} has {names or 'no categories'}")
        ids.append(cid)
    if not ids:
        raise UsageError("no categories selected")
    return tuple(sorted(set(ids)))


def evaluate_arrays(
    truth: CocoGroundTruth,
    dets: CocoDetections,
    settings: EvalSettings,
    *,
    started: float | None = None,
    analysis: AnalysisSettings | None = None,
    bootstrap: BootstrapSettings | None = None,
    slices: dict[str, np.ndarray] | None = None,
) -> EvalReport:
    """`evaluate` on already loaded and validated inputs (analysis: compute `report.analysis` with these settings;
    bootstrap: `report.bootstrap`; slices: field -> (I,) each image's value, from `slices.image_field_values`)."""
    started = time.perf_counter() if started is None else started
    if bootstrap is not None and 100 not in settings.max_dets:
        raise UsageError(f"--bootstrap needs 100 among max_dets (AP's cap), got {list(settings.max_dets)}")
    cat_ids = truth.category_ids if settings.category_ids is None else np.asarray(settings.category_ids, np.int64)
    # Map ground-truth category indices to 0..K-1 over the evaluated categories (-1: not evaluated).
    cat_slot = np.full(truth.category_ids.size, -1, np.int64)
    cat_slot[truth.category_index(cat_ids)] = np.arange(cat_ids.size)
    num_images = truth.num_images

    # Ground truth by (category, image) group, file order inside each group (pycocotools' tie-breaks use it).
    gt_cat = cat_slot[truth.ann_category_index]
    gt_sel = np.flatnonzero(gt_cat >= 0)
    gt_group_unsorted = gt_cat[gt_sel] * num_images + truth.ann_image_index[gt_sel]
    by_group = np.argsort(gt_group_unsorted, kind="stable")
    gt_order, gt_group = gt_sel[by_group], gt_group_unsorted[by_group]
    gt_crowd = truth.iscrowd[gt_order]
    gt_regular = ~gt_crowd[None, :] & ~_outside(truth.areas[gt_order], settings)  # (A, G): counted ground truth
    num_regular = np.stack([np.bincount(gt_cat[gt_order][r], minlength=cat_ids.size) for r in gt_regular], axis=1)

    det_cat_all = cat_slot[dets.category_index]
    det_sel = np.flatnonzero(det_cat_all >= 0)
    grouped = group_detections(
        dets.image_index[det_sel], det_cat_all[det_sel], dets.scores[det_sel], num_images, settings.max_dets[-1]
    )
    det_idx = det_sel[grouped.det]
    boxes = dets.boxes_xywh[det_idx]
    det_outside = _outside(boxes[:, 2] * boxes[:, 3], settings)  # pycocotools' loadRes: a result's area is w * h

    iou_thresholds = np.asarray(settings.iou_thresholds, np.float64)
    at_count_iou = np.flatnonzero(iou_thresholds == settings.count_iou)
    match_thresholds = iou_thresholds if at_count_iou.size else np.r_[iou_thresholds, settings.count_iou]
    count_t = int(at_count_iou[0]) if at_count_iou.size else iou_thresholds.size
    matched_gt = np.full(det_idx.size, -1, np.int64) if analysis is not None else None
    state = match_detections(
        grouped,
        boxes,
        gt_group,
        truth.boxes_xywh[gt_order],
        gt_crowd,
        gt_regular,
        truth.ann_ids[gt_order] != 0,
        det_outside,
        match_thresholds,
        matched_out=matched_gt,
        matched_at=(0, count_t),
    )
    det_cat = det_cat_all[det_idx]
    det_score = dets.scores[det_idx]
    acc = accumulate(
        state[:, : iou_thresholds.size],
        det_cat,
        dets.image_index[det_idx],
        grouped.rank,
        det_score,
        num_regular,
        np.asarray(settings.recall_thresholds, np.float64),
        settings.max_dets,
    )
    area_labels = settings.area_labels
    stats = summary_stats(acc.precision, acc.recall, iou_thresholds, area_labels, settings.max_dets)

    # TP/FP/FN at (count_iou, score_threshold, first area range), over the detections pycocotools keeps.
    counted = det_score >= settings.score_threshold
    count_state = state[0, count_t]
    tp = np.bincount(det_cat[counted & (count_state == TRUE_POSITIVE)], minlength=cat_ids.size)
    fp = np.bincount(det_cat[counted & (count_state == FALSE_POSITIVE)], minlength=cat_ids.size)
    fn = num_regular[:, 0] - tp
    best_all, best_per_class = best_f1_points(
        det_score, count_state == TRUE_POSITIVE, count_state == FALSE_POSITIVE, det_cat, num_regular[:, 0]
    )
    num_dets = np.bincount(det_cat_all[det_sel], minlength=cat_ids.size)
    num_gt = np.bincount(gt_cat[gt_sel], minlength=cat_ids.size)
    names = [truth.category_names[i] for i in truth.category_index(cat_ids)]
    boot = None
    if bootstrap is not None:
        from pointglip_data.evaluate.bootstrap import bootstrap_intervals

        counted_gt = gt_regular[0]
        boot = bootstrap_intervals(
            settings=bootstrap,
            num_images=num_images,
            det_class=det_cat,
            det_image=dets.image_index[det_idx],
            det_rank=grouped.rank,
            det_score=det_score,
            det_state=state[0, : iou_thresholds.size],
            gt_class=gt_cat[gt_order][counted_gt],
            gt_image=truth.ann_image_index[gt_order][counted_gt],
            num_classes=cat_ids.size,
            iou_thresholds=iou_thresholds,
            recall_thresholds=np.asarray(settings.recall_thresholds, np.float64),
            max_det=100,
            tp_code=int(TRUE_POSITIVE),
            fp_code=int(FALSE_POSITIVE),
        )
    sliced: tuple[SliceResult, ...] = ()
    if slices:
        sliced = _slices(slices, state[:, : iou_thresholds.size], det_cat, dets.image_index[det_idx], grouped.rank,
                         det_score, gt_cat[gt_order], truth.ann_image_index[gt_order], gt_regular, gt_cat[gt_sel],
                         truth.ann_image_index[gt_sel], dets.image_index[det_sel], cat_ids.size, settings)  # fmt: skip
    analyzed = None
    if analysis is not None and matched_gt is not None:
        analyzed = _analyze(truth, dets, settings, analysis, names, cat_slot, det_sel, det_idx, det_cat, det_score,
                            count_state, matched_gt, gt_order, gt_cat[gt_order], gt_regular[0])  # fmt: skip
    per_class = []
    for k, (cid, name) in enumerate(zip(cat_ids.tolist(), names)):
        s = summary_stats(
            acc.precision[:, :, k : k + 1], acc.recall[:, k : k + 1], iou_thresholds, area_labels, settings.max_dets
        )
        per_class.append(CategoryResult(
            id=cid, name=name, num_ground_truth=int(num_gt[k]), num_detections=int(num_dets[k]),
            ap=float(s[0]), ap50=float(s[1]), ap75=float(s[2]), ar100=float(s[8]),
            counts=Counts.of(int(tp[k]), int(fp[k]), int(fn[k])), best_f1=best_per_class[k],
        ))  # fmt: skip
    return EvalReport(
        settings=settings,
        stats=tuple(float(v) for v in stats),
        categories=tuple(per_class),
        counts=Counts.of(int(tp.sum()), int(fp.sum()), int(fn.sum())),
        precision=acc.precision,
        recall=acc.recall,
        scores=acc.scores,
        ground_truth=truth.source,
        results=dets.source,
        num_images=num_images,
        num_ground_truth=int(gt_sel.size),
        num_detections=int(det_sel.size),
        num_skipped=dets.num_skipped,
        skipped_examples=dets.skipped_reasons,
        seconds=time.perf_counter() - started,
        best_f1=best_all,
        analysis=analyzed,
        bootstrap=boot,
        slices=sliced,
    )


def _slices(
    values: dict[str, np.ndarray],
    state: np.ndarray,
    det_cat: np.ndarray,
    det_image: np.ndarray,
    det_rank: np.ndarray,
    det_score: np.ndarray,
    gt_cat_ordered: np.ndarray,
    gt_image_ordered: np.ndarray,
    gt_regular: np.ndarray,
    gt_cat_all: np.ndarray,
    gt_image_all: np.ndarray,
    det_image_all: np.ndarray,
    num_cats: int,
    settings: EvalSettings,
) -> tuple[SliceResult, ...]:
    """Each (field, value)'s statistics: the evaluator's states of the slice's detections re-accumulated against
    the slice's counted ground truth (pycocotools with imgIds = the slice's images)."""
    from pointglip_data.evaluate.slices import SliceResult

    iou = np.asarray(settings.iou_thresholds, np.float64)
    recall = np.asarray(settings.recall_thresholds, np.float64)
    out = []
    for field, vals in values.items():
        for value in sorted(set(vals.tolist())):
            in_slice = vals == value
            d = np.flatnonzero(in_slice[det_image])
            g = in_slice[gt_image_ordered]
            num_regular = np.stack([np.bincount(gt_cat_ordered[r & g], minlength=num_cats) for r in gt_regular], axis=1)
            acc = accumulate(state[:, :, d], det_cat[d], det_image[d], det_rank[d], det_score[d], num_regular, recall,
                             settings.max_dets)  # fmt: skip
            stats = summary_stats(acc.precision, acc.recall, iou, settings.area_labels, settings.max_dets)
            out.append(SliceResult(
                field=field, value=str(value), num_images=int(in_slice.sum()),
                num_ground_truth=int(np.count_nonzero(in_slice[gt_image_all])),
                num_detections=int(np.count_nonzero(in_slice[det_image_all])),
                stats=tuple(float(v) for v in stats),
            ))  # fmt: skip
    return tuple(out)


def _analyze(
    truth: CocoGroundTruth,
    dets: CocoDetections,
    settings: EvalSettings,
    analysis: AnalysisSettings,
    names: list[str],
    cat_slot: np.ndarray,
    det_sel: np.ndarray,
    det_idx: np.ndarray,
    det_cat: np.ndarray,
    det_score: np.ndarray,
    count_state: np.ndarray,
    matched_gt: np.ndarray,
    gt_order: np.ndarray,
    gt_cat_ordered: np.ndarray,
    gt_counted: np.ndarray,
) -> Analysis:
    """The error analysis on the evaluator's arrays (see analysis.py): detections det_idx and ground truth gt_order
    in the evaluator's grouped order, their states at count_iou and the ground truth each true positive took."""
    from pointglip_data.evaluate.analysis import Analysis, confusion_and_images
    from pointglip_data.evaluate.tide import tide_errors

    gt_all = np.flatnonzero(cat_slot[truth.ann_category_index] >= 0)  # evaluated ground truth in file order
    tide = tide_errors(
        image_pos=truth.image_file_index,
        det_image=dets.image_index[det_sel],
        det_class=cat_slot[dets.category_index[det_sel]],
        det_score=dets.scores[det_sel],
        det_boxes_xywh=dets.boxes_xywh[det_sel],
        gt_image=truth.ann_image_index[gt_all],
        gt_class=cat_slot[truth.ann_category_index[gt_all]],
        gt_boxes_xywh=truth.boxes_xywh[gt_all],
        gt_crowd=truth.iscrowd[gt_all],
        num_classes=len(names),
        settings=analysis.tide,
    )
    confusion, images = confusion_and_images(
        class_names=tuple(names),
        image_ids=truth.image_ids,
        det_image=dets.image_index[det_idx],
        det_class=det_cat,
        det_score=det_score,
        det_boxes_xywh=dets.boxes_xywh[det_idx],
        det_state=count_state,
        det_matched_gt=matched_gt,
        gt_image=truth.ann_image_index[gt_order],
        gt_class=gt_cat_ordered,
        gt_boxes_xywh=truth.boxes_xywh[gt_order],
        gt_counted=gt_counted,
        iou=settings.count_iou,
        score_threshold=settings.score_threshold,
        tp_code=int(TRUE_POSITIVE),
        fp_code=int(FALSE_POSITIVE),
    )
    return Analysis(settings=analysis, tide=tide, confusion=confusion, images=images)


def _outside(area: np.ndarray, settings: EvalSettings) -> np.ndarray:
    """(A, N) bool: area (N,) outside each area range [min_area, max_area] (bounds inclusive, as pycocotools)."""
    lo = np.array([r[1] for r in settings.area_ranges])[:, None]
    hi = np.array([r[2] for r in settings.area_ranges])[:, None]
    return (area[None, :] < lo) | (area[None, :] > hi)
