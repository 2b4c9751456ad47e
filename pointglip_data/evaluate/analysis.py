"""`evaluate --analyze`: why detections fail. TIDE's error types with the dAP each costs (`tide.py`, equal to
tidecv), the cross-category confusion matrix with a background row and column, and per-image TP / FP / FN with the
worst images.

The confusion matrix and the per-image counts are taken at the report's operating point (IoU >= count_iou, score
>= score_threshold, area range `all`) from the evaluator's own COCO matching (its state array and the ground truth
each true positive took), so they agree with report.json's `counts` to the box; only the cross-class pairs of the
leftover false positives and boxes are new work. TIDE matches in its own way (a cap of 100 per image over all
classes, first-of-equal ties, cross-class IoUs), so it computes its pairs itself.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pointglip_data.evaluate.tide import TideResult, TideSettings, greedy_first_max, image_pairs

BACKGROUND = "background"


@dataclass(frozen=True)
class AnalysisSettings:
    """tide: TIDE's thresholds and cap; worst_images: how many images the report lists by missed + false boxes."""

    tide: TideSettings = field(default_factory=TideSettings)
    worst_images: int = 20


@dataclass(frozen=True, eq=False)
class ConfusionMatrix:
    """counts: (K + 1, K + 1) int64, rows = ground-truth class, columns = detected class, the last row and column
    `background`. Diagonal: true positives. [g, d], g != d: a false positive of class d on a box of class g that no
    detection of class g matched (IoU >= iou, each box once, highest score first). [background, d]: the other false
    positives. [g, background]: boxes left unmatched. Row g sums to the class's counted ground truth, column d to its
    counted (not ignored) detections."""

    labels: tuple[str, ...]
    counts: np.ndarray
    iou: float
    score_threshold: float

    def to_dict(self) -> dict[str, Any]:
        return {
            "iou": self.iou,
            "score_threshold": self.score_threshold,
            "labels": list(self.labels),
            "counts": self.counts.tolist(),
        }


@dataclass(frozen=True, eq=False)
class ImageCounts:
    """Per image (ground-truth id order): tp, fp, fn (I,) int64 at the report's operating point."""

    image_ids: np.ndarray
    tp: np.ndarray
    fp: np.ndarray
    fn: np.ndarray

    def worst(self, n: int) -> np.ndarray:
        """Indices of the n images with the most missed + false boxes (ties: smaller image id first)."""
        bad = self.fp + self.fn
        order = np.lexsort((self.image_ids, -bad))
        order = order[bad[order] > 0]
        return order[:n]

    def to_dict(self, worst: int) -> dict[str, Any]:
        rows = self.worst(worst)
        return {
            "worst": [
                {
                    "image_id": int(self.image_ids[i]),
                    "tp": int(self.tp[i]),
                    "fp": int(self.fp[i]),
                    "fn": int(self.fn[i]),
                }
                for i in rows
            ],
            "image_id": self.image_ids.tolist(),
            "tp": self.tp.tolist(),
            "fp": self.fp.tolist(),
            "fn": self.fn.tolist(),
        }


@dataclass(frozen=True, eq=False)
class Analysis:
    """What `--analyze` adds to a report (report.json `analysis`)."""

    settings: AnalysisSettings
    tide: TideResult
    confusion: ConfusionMatrix
    images: ImageCounts

    def to_dict(self) -> dict[str, Any]:
        return {
            "tide": self.tide.to_dict(),
            "confusion": self.confusion.to_dict(),
            "images": self.images.to_dict(self.settings.worst_images),
        }


def confusion_and_images(
    *,
    class_names: tuple[str, ...],
    image_ids: np.ndarray,
    det_image: np.ndarray,
    det_class: np.ndarray,
    det_score: np.ndarray,
    det_boxes_xywh: np.ndarray,
    det_state: np.ndarray,
    det_matched_gt: np.ndarray,
    gt_image: np.ndarray,
    gt_class: np.ndarray,
    gt_boxes_xywh: np.ndarray,
    gt_counted: np.ndarray,
    iou: float,
    score_threshold: float,
    tp_code: int,
    fp_code: int,
) -> tuple[ConfusionMatrix, ImageCounts]:
    """The confusion matrix and per-image counts from the evaluator's matching at one (IoU, area range).

    det_*: (D,) the evaluator's kept detections; det_state (D,) its IGNORED / TRUE_POSITIVE / FALSE_POSITIVE codes at
    `iou`; det_matched_gt (D,) the ground truth each true positive took (-1 otherwise). gt_*: (G,) its ground truth;
    gt_counted (G,) bool: not crowd and inside the area range. Classes 0..K-1, images 0..I-1.
    """
    k = len(class_names)
    num_images = image_ids.size
    counted = det_score >= score_threshold
    tp = counted & (det_state == tp_code)
    fp = counted & (det_state == fp_code)
    matrix = np.zeros((k + 1, k + 1), np.int64)
    np.add.at(matrix, (det_class[tp], det_class[tp]), 1)
    free_gt = gt_counted.copy()
    free_gt[det_matched_gt[tp]] = False

    # Leftover false positives on leftover boxes of another class: greedy, highest score first within an image.
    fp_idx = np.flatnonzero(fp)
    fp_order = fp_idx[np.lexsort((fp_idx, -det_score[fp_idx], det_image[fp_idx]))]
    g_idx = np.flatnonzero(free_gt)
    confused_gt = np.full(fp_order.size, -1, np.int64)
    if fp_order.size and g_idx.size:
        pd, pg, piou = image_pairs(
            det_image[fp_order], det_boxes_xywh[fp_order], gt_image[g_idx], gt_boxes_xywh[g_idx], iou
        )
        other = det_class[fp_order][pd] != gt_class[g_idx][pg]
        pd, pg, piou = pd[other], pg[other], piou[other]
        zero = np.zeros(fp_order.size, np.int64)
        confused_gt = greedy_first_max(pd, pg, piou, det_image[fp_order], zero, fp_order.size, g_idx.size, iou)
    hit = confused_gt >= 0
    gt_hit = g_idx[confused_gt[hit]]
    np.add.at(matrix, (gt_class[gt_hit], det_class[fp_order[hit]]), 1)
    np.add.at(matrix, (np.full((~hit).sum(), k), det_class[fp_order[~hit]]), 1)
    free_gt[gt_hit] = False
    missed = np.flatnonzero(free_gt)
    np.add.at(matrix, (gt_class[missed], np.full(missed.size, k)), 1)
    confusion = ConfusionMatrix(
        labels=(*class_names, BACKGROUND), counts=matrix, iou=iou, score_threshold=score_threshold
    )

    tp_img = np.bincount(det_image[tp], minlength=num_images)
    fp_img = np.bincount(det_image[fp], minlength=num_images)
    fn_img = np.bincount(gt_image[gt_counted], minlength=num_images) - tp_img
    return confusion, ImageCounts(image_ids=image_ids, tp=tp_img, fp=fp_img, fn=fn_img)
