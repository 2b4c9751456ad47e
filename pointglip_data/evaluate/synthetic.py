"""Seeded synthetic COCO ground truth and detections, for the differential tests and tools/bench_eval.py.

Detections are mostly jittered copies of ground-truth boxes (sometimes with the wrong class) plus random boxes, so
every IoU regime, score tie and crowd case occurs. Every random choice comes from the Generator passed in.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class SyntheticSpec:
    """Sizes and rates of one synthetic case (means; counts are Poisson per image).

    score_decimals: scores rounded to this many decimals (fewer: more ties). zero_area / subpixel: share of boxes
    with zero width or height / sides under one pixel. area_jitter: relative noise of the `area` field against the
    box (COCO's area is the mask's, not the box's). crowd: share of ground truth marked iscrowd.
    """

    num_images: int = 500
    num_categories: int = 10
    gt_per_image: float = 15.0
    dets_per_image: float = 100.0
    image_size: tuple[int, int] = (1600, 900)
    crowd: float = 0.01
    wrong_class: float = 0.1
    random_dets: float = 0.3
    score_decimals: int = 3
    zero_area: float = 0.0
    subpixel: float = 0.0
    area_jitter: float = 0.2
    first_image_id: int = 1


def make_case(spec: SyntheticSpec, rng: np.random.Generator) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """A COCO ground-truth dict and a COCO results list drawn from `spec` with `rng`."""
    width, height = spec.image_size
    image_ids = np.arange(spec.first_image_id, spec.first_image_id + spec.num_images)
    images = [{"id": int(i), "file_name": f"{i:08d}.jpg", "width": width, "height": height} for i in image_ids]
    categories = [{"id": k + 1, "name": f"class_{k + 1}", "supercategory": "thing"} for k in range(spec.num_categories)]

    n_gt = rng.poisson(spec.gt_per_image, spec.num_images)
    gt_image = np.repeat(image_ids, n_gt)
    gt_boxes = _random_boxes(rng, gt_image.size, width, height, spec)
    gt_cat = rng.integers(1, spec.num_categories + 1, gt_image.size)
    gt_area = gt_boxes[:, 2] * gt_boxes[:, 3] * (1 + spec.area_jitter * (rng.random(gt_image.size) - 0.5))
    crowd = rng.random(gt_image.size) < spec.crowd
    annotations = [
        {"id": i + 1, "image_id": int(img), "category_id": int(c), "bbox": b, "area": float(a), "iscrowd": int(cr)}
        for i, (img, c, b, a, cr) in enumerate(zip(gt_image, gt_cat, gt_boxes.tolist(), gt_area, crowd))
    ]

    n_det = rng.poisson(spec.dets_per_image, spec.num_images)
    det_image = np.repeat(image_ids, n_det)
    n = det_image.size
    det_boxes = _random_boxes(rng, n, width, height, spec)
    det_cat = rng.integers(1, spec.num_categories + 1, n)
    det_score = rng.random(n) * 0.6
    # Most detections copy a ground-truth box of their image (jittered by up to ~30% of its size).
    first_gt = np.cumsum(n_gt) - n_gt
    img_pos = det_image - spec.first_image_id
    has_gt = n_gt[img_pos] > 0
    near = has_gt & (rng.random(n) >= spec.random_dets)
    pick = first_gt[img_pos[near]] + (rng.random(near.sum()) * n_gt[img_pos[near]]).astype(np.int64)
    src = gt_boxes[pick]
    jitter = (rng.random((pick.size, 4)) - 0.5) * rng.choice([0.05, 0.2, 0.6], (pick.size, 1))
    det_boxes[near] = np.c_[src[:, :2] + jitter[:, :2] * src[:, 2:], src[:, 2:] * (1 + jitter[:, 2:])]
    det_cat[near] = np.where(rng.random(pick.size) < spec.wrong_class, det_cat[near], gt_cat[pick])
    det_score[near] = 0.3 + 0.7 * rng.random(pick.size)
    det_boxes[:, 2:] = np.maximum(det_boxes[:, 2:], 0.0)
    det_score = np.round(det_score, spec.score_decimals)
    results = [
        {"image_id": int(img), "category_id": int(c), "bbox": b, "score": float(s)}
        for img, c, b, s in zip(det_image, det_cat, det_boxes.tolist(), det_score)
    ]
    gt = {
        "info": {"description": "pointglip-data synthetic evaluation case"},
        "images": images,
        "annotations": annotations,
        "categories": categories,
    }
    return gt, results


def _random_boxes(rng: np.random.Generator, n: int, width: int, height: int, spec: SyntheticSpec) -> np.ndarray:
    """(n, 4) float64 [x, y, w, h] boxes with log-uniform sides (8..400 px, so all three COCO area ranges occur)."""
    w = np.exp(rng.uniform(np.log(8), np.log(400), n))
    h = w * np.exp(rng.uniform(-0.7, 0.7, n))
    x = rng.uniform(0, width, n) - w / 2
    y = rng.uniform(0, height, n) - h / 2
    boxes = np.c_[x, y, w, h]
    special = rng.random(n)
    zero = special < spec.zero_area
    boxes[zero, 2 + rng.integers(0, 2, zero.sum())] = 0.0
    sub = (special >= spec.zero_area) & (special < spec.zero_area + spec.subpixel)
    boxes[sub, 2:] = rng.uniform(0.05, 1.0, (sub.sum(), 2))
    return np.asarray(np.round(boxes, 2), dtype=np.float64)
