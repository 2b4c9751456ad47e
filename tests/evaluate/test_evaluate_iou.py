"""Box IoU: bit-identical to pycocotools' maskUtils.iou (bbIou), crowd semantics included."""

from __future__ import annotations

import numpy as np
from pycocotools import mask as mask_utils

from pointglip_data.evaluate import box_iou_xywh


def _random_boxes(rng: np.random.Generator, n: int) -> np.ndarray:
    boxes = np.c_[rng.uniform(-5, 60, (n, 2)), np.exp(rng.uniform(-3, 4, (n, 2)))]
    boxes[rng.random(n) < 0.1, 2] = 0.0  # zero width
    return np.round(boxes, int(rng.integers(0, 6)))


def test_box_iou_is_bit_identical_to_pycocotools() -> None:
    rng = np.random.default_rng(0)
    for _ in range(50):
        dets, gts = _random_boxes(rng, int(rng.integers(1, 40))), _random_boxes(rng, int(rng.integers(1, 30)))
        crowd = rng.random(len(gts)) < 0.3
        ours = box_iou_xywh(dets, gts, crowd)
        theirs = mask_utils.iou(dets.tolist(), gts.tolist(), crowd.astype(np.uint8).tolist())
        np.testing.assert_array_equal(ours, theirs)


def test_box_iou_crowd_uses_the_detection_area() -> None:
    det = np.array([[10.0, 10.0, 10.0, 10.0]])
    region = np.array([[0.0, 0.0, 100.0, 100.0]])
    assert box_iou_xywh(det, region, np.array([True]))[0, 0] == 1.0  # wholly inside the crowd region
    assert box_iou_xywh(det, region, np.array([False]))[0, 0] == 100.0 / 10000.0
    assert box_iou_xywh(det, np.array([[20.0, 0.0, 5.0, 5.0]]))[0, 0] == 0.0  # touching edges do not overlap
    assert box_iou_xywh(np.zeros((0, 4)), region).shape == (0, 1)
