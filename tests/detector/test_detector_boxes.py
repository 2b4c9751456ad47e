"""Box operations and NMS against plain reference implementations."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from pointglip_data.detector.boxes import (  # noqa: E402
    batched_nms,
    box_iou,
    cxcywh_to_xyxy,
    generalized_iou_aligned,
    nms,
    xywh_to_xyxy,
    xyxy_to_xywh,
)


def random_boxes(rng: np.random.Generator, n: int, extent: float = 100.0) -> torch.Tensor:
    xy = rng.uniform(0, extent, (n, 2))
    wh = rng.uniform(1, extent / 3, (n, 2))
    return torch.from_numpy(np.concatenate((xy, xy + wh), axis=1))


def reference_iou(a: np.ndarray, b: np.ndarray) -> float:
    iw = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    ih = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = iw * ih
    return inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter)


def reference_nms(boxes: np.ndarray, scores: np.ndarray, thr: float) -> list[int]:
    order = sorted(range(len(scores)), key=lambda i: -scores[i])  # Python's sort is stable
    keep: list[int] = []
    for i in order:
        if all(reference_iou(boxes[i], boxes[k]) <= thr for k in keep):
            keep.append(i)
    return keep


def test_conversions_round_trip():
    rng = np.random.default_rng(0)
    b = random_boxes(rng, 20)
    assert torch.allclose(xywh_to_xyxy(xyxy_to_xywh(b)), b)
    cx = 0.5 * (b[:, 0] + b[:, 2])
    cy = 0.5 * (b[:, 1] + b[:, 3])
    cxcywh = torch.stack((cx, cy, b[:, 2] - b[:, 0], b[:, 3] - b[:, 1]), 1)
    assert torch.allclose(cxcywh_to_xyxy(cxcywh), b)


def test_box_iou_matches_reference():
    rng = np.random.default_rng(1)
    a, b = random_boxes(rng, 15), random_boxes(rng, 9)
    got = box_iou(a, b).numpy()
    want = np.array([[reference_iou(x, y) for y in b.numpy()] for x in a.numpy()])
    np.testing.assert_allclose(got, want, atol=1e-12)


def test_giou_properties():
    rng = np.random.default_rng(2)
    a, b = random_boxes(rng, 50), random_boxes(rng, 50)
    g = generalized_iou_aligned(a, b)
    iou = torch.diagonal(box_iou(a, b))
    assert torch.all(g <= iou + 1e-9) and torch.all(g >= -1 - 1e-9)
    assert torch.allclose(generalized_iou_aligned(a, a), torch.ones(50, dtype=a.dtype))
    far = torch.tensor([[0.0, 0, 1, 1]], dtype=torch.float64)
    away = torch.tensor([[99.0, 99, 100, 100]], dtype=torch.float64)
    assert float(generalized_iou_aligned(far, away)) < -0.99


@pytest.mark.parametrize("seed", range(6))
def test_nms_matches_greedy_reference(seed):
    rng = np.random.default_rng(seed)
    boxes = random_boxes(rng, 80, extent=60)
    scores = torch.from_numpy(rng.uniform(0, 1, 80))
    if seed % 2:  # tied scores keep input order
        scores = torch.round(scores * 4) / 4
    for thr in (0.3, 0.5, 0.7):
        got = nms(boxes, scores, thr).tolist()
        assert got == reference_nms(boxes.numpy(), scores.numpy(), thr)
        assert nms(boxes, scores, thr, max_keep=5).tolist() == got[:5]


def test_batched_nms_never_suppresses_across_classes():
    box = torch.tensor([[10.0, 10, 50, 50]] * 3, dtype=torch.float64)
    scores = torch.tensor([0.9, 0.8, 0.7], dtype=torch.float64)
    labels = torch.tensor([0, 1, 0])
    assert batched_nms(box, scores, labels, 0.5).tolist() == [0, 1]
    rng = np.random.default_rng(7)
    boxes = random_boxes(rng, 60, extent=50)
    scores = torch.from_numpy(rng.uniform(0, 1, 60))
    labels = torch.from_numpy(rng.integers(0, 3, 60))
    got = set(batched_nms(boxes, scores, labels, 0.5).tolist())
    want = set()
    for c in range(3):
        idx = np.flatnonzero(labels.numpy() == c)
        want |= {int(idx[i]) for i in reference_nms(boxes.numpy()[idx], scores.numpy()[idx], 0.5)}
    assert got == want


def test_nms_empty():
    assert nms(torch.zeros((0, 4)), torch.zeros(0), 0.5).numel() == 0
    assert batched_nms(torch.zeros((0, 4)), torch.zeros(0), torch.zeros(0, dtype=torch.long), 0.5).numel() == 0


def test_finalize_clips_thresholds_suppresses_per_class_and_caps():
    from pointglip_data.detector.infer import Detections, DetectSettings, finalize

    boxes = np.array(
        [[-5.0, 10, 50, 60], [0, 10, 50, 60], [0, 10, 50, 60], [60, 60, 90, 95], [10, 10, 10, 20], [1, 1, 5, 5]]
    )
    scores = np.array([0.9, 0.8, 0.7, 0.6, 0.95, 0.01])
    labels = np.array([0, 0, 1, 0, 0, 1])
    out = finalize(Detections(boxes, scores, labels), 80, 90, DetectSettings(score_thr=0.05, nms_iou=0.5))
    # The zero-width box and the 0.01 score go; box 1 is suppressed by box 0 (same class), box 2 is another class.
    assert out.scores.tolist() == [0.9, 0.7, 0.6]
    assert out.boxes_xyxy[0].tolist() == [0, 10, 50, 60] and out.boxes_xyxy[2].tolist() == [60, 60, 80, 90]
    capped = finalize(Detections(boxes, scores, labels), 80, 90, DetectSettings(max_dets=2))
    assert capped.scores.tolist() == [0.9, 0.7]
