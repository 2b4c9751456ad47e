"""COCO box AP of detections against ground truth, for validation during training and for the experiments.

One small function so the detector does not care which evaluator computes the numbers: the toolkit's own
`pointglip_data.evaluate` (pycocotools-exact) where it is installed, otherwise pycocotools itself.
"""

from __future__ import annotations

import contextlib
import copy
import io
from dataclasses import dataclass, field
from typing import Any

import numpy as np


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
    try:
        from pointglip_data.evaluate import evaluate  # the toolkit's evaluator, once installed
    except ImportError:
        evaluate = None
    if evaluate is not None:
        return _with_toolkit(evaluate, gt, results)
    return _with_pycocotools(gt, results)


def _with_toolkit(evaluate, gt, results) -> Scores:
    report = evaluate(gt, results, allow_empty=True)
    per = {c.name: float(c.ap50) for c in report.categories}
    return Scores(float(report.stats[0]), float(report.stats[1]), float(report.stats[2]), per, "pointglip")


def _with_pycocotools(gt: dict[str, Any], results: list[dict[str, Any]]) -> Scores:
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    names = {c["id"]: c["name"] for c in gt["categories"]}
    if not results:
        return Scores(0.0, 0.0, 0.0, {n: 0.0 for n in names.values()}, "pycocotools")
    with contextlib.redirect_stdout(io.StringIO()):
        coco_gt = COCO()
        coco_gt.dataset = copy.deepcopy(gt)
        coco_gt.createIndex()
        coco_dt = coco_gt.loadRes(copy.deepcopy(results))
        ev = COCOeval(coco_gt, coco_dt, "bbox")
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    precision = ev.eval["precision"]  # (iou, recall, category, area, maxdets)
    per = {}
    for k, cid in enumerate(ev.params.catIds):
        p = precision[0, :, k, 0, -1]
        p = p[p > -1]
        per[names[cid]] = float(p.mean()) if p.size else -1.0
    s = ev.stats
    return Scores(float(s[0]), float(s[1]), float(s[2]), per, "pycocotools")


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
