"""`evaluate --bootstrap N --seed S`: percentile confidence intervals over images for AP, AP50, AP75 and each
class's AP.

Each replicate draws I images with replacement from the I images (numpy's Generator seeded with S, so a seed gives
the same intervals on any machine) and recomputes the statistics from the evaluator's matching: a drawn image's
detections and ground truth count as often as it was drawn. Matching is per image, so it does not change; only the
accumulation is redone, in a compiled loop over the detections (kernels.py). The interval is the percentile
interval of the N replicate values (numpy's linear interpolation), at `confidence` (default 95%: 2.5th to 97.5th).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from pointglip_data.errors import UsageError

MAX_REPLICATES = 100_000
_CHUNK = 64  # replicates per kernel call (bounds the (chunk, images) weight matrix)


@dataclass(frozen=True)
class BootstrapSettings:
    """replicates: N in 1..100,000; seed: the Generator's seed (an integer >= 0); confidence: in (0, 1)."""

    replicates: int
    seed: int = 0
    confidence: float = 0.95

    def __post_init__(self) -> None:
        n = self.replicates
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not (1 <= n <= MAX_REPLICATES):
            raise UsageError(f"--bootstrap: {n!r} replicates is outside 1..{MAX_REPLICATES:,}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise UsageError(f"--seed: {self.seed!r} is not an integer >= 0")
        if not (0.0 < float(self.confidence) < 1.0) or math.isnan(float(self.confidence)):
            raise UsageError(f"bootstrap confidence {self.confidence!r} is outside (0, 1)")


@dataclass(frozen=True)
class Interval:
    """low / high: the percentile interval; undefined: replicates where the value was undefined (no ground truth
    drawn), left out of the percentiles; None bounds when every replicate was undefined."""

    low: float | None
    high: float | None
    undefined: int = 0

    def to_dict(self) -> dict[str, Any]:
        return {"low": self.low, "high": self.high, "undefined": self.undefined}


@dataclass(frozen=True)
class BootstrapResult:
    """Intervals for AP, AP50, AP75 (metrics) and each evaluated class's AP (classes, in the report's order)."""

    settings: BootstrapSettings
    metrics: dict[str, Interval]
    classes: tuple[Interval, ...]
    values: dict[str, np.ndarray] | None = None  # per replicate: AP, AP50, AP75 (B,) and class_ap (B, K); not saved

    def to_dict(self, class_ids: list[int], class_names: list[str]) -> dict[str, Any]:
        return {
            "method": "percentile, images drawn with replacement",
            "replicates": self.settings.replicates,
            "seed": self.settings.seed,
            "confidence": self.settings.confidence,
            "metrics": {k: v.to_dict() for k, v in self.metrics.items()},
            "categories": [
                {"id": i, "name": n, "AP": c.to_dict()} for i, n, c in zip(class_ids, class_names, self.classes)
            ],
        }


def bootstrap_intervals(
    *,
    settings: BootstrapSettings,
    num_images: int,
    det_class: np.ndarray,
    det_image: np.ndarray,
    det_rank: np.ndarray,
    det_score: np.ndarray,
    det_state: np.ndarray,
    gt_class: np.ndarray,
    gt_image: np.ndarray,
    num_classes: int,
    iou_thresholds: np.ndarray,
    recall_thresholds: np.ndarray,
    max_det: int,
    tp_code: int,
    fp_code: int,
) -> BootstrapResult:
    """Intervals from the evaluator's arrays: det_* (D,) its kept detections (class 0..K-1, image 0..I-1, rank in
    their (image, class), score) with det_state (T, D) their codes at area `all`; gt_class / gt_image (G,) the
    counted ground truth (area `all`, not crowd)."""
    from pointglip_data.evaluate.kernels import bootstrap_class_ap  # numba: imported by --bootstrap only

    keep = det_rank < max_det
    idx = np.flatnonzero(keep)
    order = idx[np.lexsort((det_rank[idx], det_image[idx], -det_score[idx], det_class[idx]))]  # as accumulate
    cls_sorted = det_class[order]
    state = det_state[:, order].T  # (D, T)
    is_tp = state == tp_code
    any_tp = is_tp.any(axis=1)
    # Cut each class after its last true positive (at any threshold): later detections change no precision read.
    last = np.full(num_classes, -1, np.int64)
    np.maximum.at(last, cls_sorted[any_tp], np.flatnonzero(any_tp))
    pos = np.arange(order.size)
    live = pos <= last[cls_sorted]
    all_fp = (state == fp_code).all(axis=1)
    mixed = live & ~all_fp  # the detections that need every threshold looked at
    shared = live & all_fp  # the others: a false positive at every threshold
    m_pos = np.flatnonzero(mixed)
    class_ptr = np.r_[0, np.cumsum(np.bincount(cls_sorted[m_pos], minlength=num_classes))]
    # Before mixed detection m: the shared ones since the previous mixed one. A class's live detections end with a
    # mixed one (its last true positive), so the gaps of all classes tile the shared ones in order.
    f_pos = np.flatnonzero(shared)
    gap_ptr = np.r_[0, np.searchsorted(f_pos, m_pos, side="left")].astype(np.int64)
    tp_per = np.zeros((num_classes, state.shape[1]), np.int64)
    np.add.at(tp_per, cls_sorted[m_pos], is_tp[m_pos].astype(np.int64))
    max_events = int(tp_per.max()) if tp_per.size else 0
    mixed_image = det_image[order][m_pos].astype(np.int64)
    mixed_state = np.ascontiguousarray(state[m_pos])
    fp_image = det_image[order][f_pos].astype(np.int64)
    key = gt_class.astype(np.int64) * num_images + gt_image
    uniq, gt_count = np.unique(key, return_counts=True)
    gt_k, gt_img = np.divmod(uniq, num_images)
    gt_ptr = np.r_[0, np.cumsum(np.bincount(gt_k, minlength=num_classes))]

    ap_btk = np.empty((settings.replicates, iou_thresholds.size, num_classes))
    for start, weights in draw_weights(settings, num_images):
        b = weights.shape[0]
        ap_btk[start : start + b] = bootstrap_class_ap(
            weights, class_ptr, mixed_image, mixed_state, gap_ptr, fp_image, tp_code, fp_code, gt_ptr, gt_img,
            gt_count.astype(np.float64), recall_thresholds, max_events,
        )  # fmt: skip

    def at(value: float) -> np.ndarray:
        hit = np.flatnonzero(iou_thresholds == value)  # by value, as pycocotools' summarize looks it up
        return ap_btk[:, hit[0], :] if hit.size else np.full((settings.replicates, num_classes), np.nan)

    with warnings.catch_warnings():  # an all-undefined replicate is expected: no "Mean of empty slice"
        warnings.simplefilter("ignore", RuntimeWarning)
        per_rep = {
            "AP": np.nanmean(ap_btk.reshape(settings.replicates, -1), axis=1),
            "AP50": np.nanmean(at(0.5), axis=1),
            "AP75": np.nanmean(at(0.75), axis=1),
        }
        per_class = np.nanmean(ap_btk, axis=1)  # (B, K)
    lo_q, hi_q = 50 * (1 - settings.confidence), 50 * (1 + settings.confidence)
    metrics = {k: _interval(v, lo_q, hi_q) for k, v in per_rep.items()}
    classes = tuple(_interval(per_class[:, k], lo_q, hi_q) for k in range(num_classes))
    values = {**per_rep, "class_ap": per_class}
    return BootstrapResult(settings=settings, metrics=metrics, classes=classes, values=values)


def draw_weights(settings: BootstrapSettings, num_images: int) -> Iterator[tuple[int, np.ndarray]]:
    """(first replicate, (b, I) int64 draw counts) in chunks: replicate j draws I image indices with replacement,
    row j of `Generator(PCG64(seed)).integers(0, I, size=(b, I))` chunk by chunk."""
    rng = np.random.default_rng(settings.seed)
    for start in range(0, settings.replicates, _CHUNK):
        b = min(_CHUNK, settings.replicates - start)
        draws = rng.integers(0, num_images, size=(b, num_images))
        flat = (np.arange(b)[:, None] * num_images + draws).ravel()
        yield start, np.bincount(flat, minlength=b * num_images).reshape(b, num_images)


def _interval(values: np.ndarray, lo_q: float, hi_q: float) -> Interval:
    ok = values[~np.isnan(values)]
    undefined = int(values.size - ok.size)
    if not ok.size:
        return Interval(None, None, undefined)
    low, high = np.percentile(ok, [lo_q, hi_q])
    return Interval(float(low), float(high), undefined)
