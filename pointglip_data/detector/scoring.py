"""COCO box AP of detections against ground truth, for validation during training and for the experiments.

One small function so the detector does not care how the numbers are computed: the toolkit's own evaluator
(`pointglip_data.evaluate`, pycocotools-exact). It used to fall back to pycocotools when that failed to import,
which hid a broken install behind other numbers; now an import error is an import error.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pointglip_data.evaluate import evaluate


@dataclass(frozen=True)
class Scores:
    """AP (0.50:0.95), AP50, AP75 in [0, 1] (-1 where no ground truth), and AP50 per category name."""

    ap: float
    ap50: float
    ap75: float
    per_class_ap50: dict[str, float] = field(default_factory=dict)
    evaluator: str = ""


def score_detections(gt: dict[str, Any], results: list[dict[str, Any]]) -> Scores:
    """Score COCO `results` against the COCO dict `gt` (bbox AP, maxDets 100, as pycocotools' summary)."""
    if not gt.get("annotations"):
        return Scores(-1.0, -1.0, -1.0, {}, "none")
    report = evaluate(gt, results, allow_empty=True)
    per = {c.name: float(c.ap50) for c in report.categories}
    return Scores(float(report.stats[0]), float(report.stats[1]), float(report.stats[2]), per, "pointglip")


def subset_gt(gt: dict[str, Any], image_ids: set[int], category_ids: set[int]) -> dict[str, Any]:
    """A COCO dict restricted to some images and categories (annotations of other categories dropped)."""
    return {
        "images": [im for im in gt["images"] if im["id"] in image_ids],
        "annotations": [
            a for a in gt.get("annotations", []) if a["image_id"] in image_ids and a["category_id"] in category_ids
        ],
        "categories": [c for c in gt["categories"] if c["id"] in category_ids],
    }


def mean_std(values: list[float]) -> tuple[float, float]:
    """Mean and (population) standard deviation of a list of scores."""
    arr = np.asarray(values, dtype=np.float64)
    return float(arr.mean()), float(arr.std())
