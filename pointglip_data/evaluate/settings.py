"""Evaluation settings: one frozen dataclass, validated on construction and recorded in every report."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from pointglip_data.errors import UsageError

# Built exactly as pycocotools' Params.setDetParams builds them (np.linspace, so 0.9 is 0.8999999999999999).
COCO_IOU_THRESHOLDS: tuple[float, ...] = tuple(
    np.linspace(0.5, 0.95, int(np.round((0.95 - 0.5) / 0.05)) + 1, endpoint=True).tolist()
)
COCO_RECALL_THRESHOLDS: tuple[float, ...] = tuple(
    np.linspace(0.0, 1.00, int(np.round((1.00 - 0.0) / 0.01)) + 1, endpoint=True).tolist()
)
COCO_MAX_DETS: tuple[int, ...] = (1, 10, 100)
COCO_AREA_RANGES: tuple[tuple[str, float, float], ...] = (
    ("all", 0.0**2, 1e5**2),
    ("small", 0.0**2, 32.0**2),
    ("medium", 32.0**2, 96.0**2),
    ("large", 96.0**2, 1e5**2),
)


@dataclass(frozen=True)
class EvalSettings:
    """How `evaluate` scores detections (defaults: pycocotools' COCOeval, iouType "bbox").

    iou_thresholds: IoU thresholds T (default 0.50:0.05:0.95). recall_thresholds: R recall points (default 0:0.01:1).
    max_dets: at least three detection caps per image and category (pycocotools sorts them; the summary uses the
    first three). area_ranges: (label, min_area, max_area) on the ground truth's `area` field; the summary looks up
    the labels all/small/medium/large. category_ids: evaluate only these ground-truth categories (None: all).
    score_threshold / count_iou: where the TP/FP/FN counts are taken (score >= threshold, IoU >= count_iou, first
    area range).
    """

    iou_thresholds: tuple[float, ...] = COCO_IOU_THRESHOLDS
    recall_thresholds: tuple[float, ...] = COCO_RECALL_THRESHOLDS
    max_dets: tuple[int, ...] = COCO_MAX_DETS
    area_ranges: tuple[tuple[str, float, float], ...] = COCO_AREA_RANGES
    category_ids: tuple[int, ...] | None = None
    score_threshold: float = 0.5
    count_iou: float = 0.5

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "iou_thresholds", _floats("iou_thresholds", self.iou_thresholds, lo=0.0, hi=1.0))
        set_(self, "recall_thresholds", _floats("recall_thresholds", self.recall_thresholds, lo=0.0, hi=1.0))
        if list(self.recall_thresholds) != sorted(self.recall_thresholds):
            raise UsageError("recall_thresholds must be increasing")
        dets = tuple(sorted(_int(v, "max_dets") for v in self.max_dets))
        if len(dets) < 3 or len(set(dets)) != len(dets) or dets[0] < 1:
            raise UsageError(f"max_dets must be at least three distinct positive integers (got {list(self.max_dets)})")
        set_(self, "max_dets", dets)
        ranges = []
        for item in self.area_ranges:
            if len(item) != 3:
                raise UsageError(f"area_ranges entries are (label, min_area, max_area), got {item!r}")
            label, lo, hi = item
            lo, hi = float(lo), float(hi)
            if not isinstance(label, str) or math.isnan(lo) or math.isnan(hi) or lo > hi:
                raise UsageError(f"area range {item!r} must be (label, min_area, max_area) with min <= max")
            ranges.append((label, lo, hi))
        if not ranges:
            raise UsageError("area_ranges must not be empty")
        set_(self, "area_ranges", tuple(ranges))
        if self.category_ids is not None:
            set_(self, "category_ids", tuple(sorted({_int(v, "category_ids") for v in self.category_ids})))
            if not self.category_ids:
                raise UsageError("category_ids must not be empty (use None for all categories)")
        set_(self, "score_threshold", _floats("score_threshold", (self.score_threshold,))[0])
        set_(self, "count_iou", _floats("count_iou", (self.count_iou,), lo=0.0, hi=1.0)[0])

    @property
    def area_labels(self) -> tuple[str, ...]:
        return tuple(label for label, _, _ in self.area_ranges)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["area_ranges"] = [{"label": a, "min_area": lo, "max_area": hi} for a, lo, hi in self.area_ranges]
        d["category_ids"] = None if self.category_ids is None else list(self.category_ids)
        for k in ("iou_thresholds", "recall_thresholds", "max_dets"):
            d[k] = list(d[k])
        return d


def _floats(name: str, values: Sequence[Any], *, lo: float = -math.inf, hi: float = math.inf) -> tuple[float, ...]:
    try:
        out = tuple(float(v) for v in values)
    except (TypeError, ValueError):
        raise UsageError(f"{name} must be numbers (got {values!r})") from None
    if not out:
        raise UsageError(f"{name} must not be empty")
    for v in out:
        if not (lo <= v <= hi):
            raise UsageError(f"{name}: {v!r} is outside [{lo}, {hi}]")
    return out


def _int(value: Any, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise UsageError(f"{name}: {value!r} is not an integer")
    return int(value)
