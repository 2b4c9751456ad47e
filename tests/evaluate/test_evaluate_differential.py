"""Differential tests: evaluate() against pycocotools' COCOeval (iouType bbox) on random and hand-built cases.

Every precision / recall / score array must be bit-identical and every statistic and per-class AP within 1e-12.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from evaluate_reference import (
    check_against_pycocotools,
    pycocotools_eval,
    random_case,
    reference_counts,
)
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pointglip_data.errors import PointglipWarning
from pointglip_data.evaluate import evaluate

SEEDS_PER_BATCH = 60


@pytest.mark.parametrize("batch", range(5))
def test_evaluate_random_cases_match_pycocotools(batch: int) -> None:
    """300 seeded random cases: sizes, crowd, ties, >100 dets, degenerate boxes, non-default settings."""
    rng = np.random.default_rng(1000 + batch)
    for _ in range(SEEDS_PER_BATCH):
        gt, results, kwargs = random_case(rng)
        check_against_pycocotools(gt, results, **kwargs)


def test_evaluate_counts_match_pycocotools_eval_imgs() -> None:
    rng = np.random.default_rng(7)
    thresholds = [*np.linspace(0.5, 0.95, 10), 0.6]  # 0.6 is not a COCO threshold: counted on its own
    for _ in range(40):
        gt, results, _ = random_case(rng)
        ref = pycocotools_eval(gt, results, iou_thresholds=thresholds)
        for iou, thr in ((0.5, 0.5), (0.75, 0.0), (0.5, 0.9), (0.6, 0.3)):
            report = evaluate(gt, results, allow_empty=True, count_iou=iou, score_threshold=thr)
            tp, fp, fn = reference_counts(ref, iou, thr)
            assert [c.counts.tp for c in report.categories] == tp.tolist()
            assert [c.counts.fp for c in report.categories] == fp.tolist()
            assert [c.counts.fn for c in report.categories] == fn.tolist()
            assert (report.counts.tp, report.counts.fp, report.counts.fn) == (tp.sum(), fp.sum(), fn.sum())


# --- hand-built edge cases ------------------------------------------------------------------------------------


def _gt(annotations, images=(1, 2, 3), categories=(1, 2, 3)):
    anns = []
    for i, a in enumerate(annotations):
        img, cat, box = a[:3]
        extra = a[3] if len(a) > 3 else {}
        anns.append(
            {
                "id": i + 1,
                "image_id": img,
                "category_id": cat,
                "bbox": list(box),
                "area": extra.get("area", box[2] * box[3]),
                "iscrowd": extra.get("iscrowd", 0),
            }
        )
    return {
        "images": [{"id": i} for i in images],
        "annotations": anns,
        "categories": [{"id": c, "name": f"c{c}"} for c in categories],
    }


def _dets(rows):
    return [{"image_id": img, "category_id": cat, "bbox": list(box), "score": s} for img, cat, box, s in rows]


BASE_GT = [
    (1, 1, (10, 10, 50, 50)),
    (1, 1, (100, 100, 20, 20)),
    (1, 2, (200, 50, 120, 80)),
    (2, 1, (5, 5, 30, 30)),
    (2, 2, (40, 40, 200, 150)),
]


def test_evaluate_images_without_ground_truth_or_detections() -> None:
    gt = _gt(BASE_GT, images=(1, 2, 3, 4))  # images 3 and 4 have no ground truth
    dets = _dets(
        [
            (1, 1, (11, 11, 50, 50), 0.9),
            (3, 1, (0, 0, 40, 40), 0.95),
            (3, 2, (5, 5, 5, 5), 0.3),
            (2, 2, (45, 40, 200, 150), 0.8),
        ]
    )  # image 4 has no detection, image 2 lacks a class-1 one
    report = check_against_pycocotools(gt, dets)
    assert report.num_images == 4


def test_evaluate_category_without_ground_truth_or_detections() -> None:
    gt = _gt(BASE_GT, categories=(1, 2, 3, 4))  # 3 and 4 have no ground truth
    dets = _dets([(1, 1, (10, 10, 50, 50), 0.9), (1, 3, (0, 0, 10, 10), 0.8), (2, 3, (1, 1, 9, 9), 0.7)])
    report = check_against_pycocotools(gt, dets)  # class 2 has ground truth but no detection
    assert report.category(3).ap == -1 and report.category(4).ap == -1
    assert report.category(2).ap == 0.0
    assert report.category(3).counts.fp == 2


def test_evaluate_crowd_regions() -> None:
    crowd = {"iscrowd": 1, "area": 300 * 200}
    gt = _gt(BASE_GT + [(1, 1, (300, 300, 300, 200), crowd), (2, 2, (0, 0, 30, 30), crowd)])
    dets = _dets(
        [
            (1, 1, (310, 310, 40, 40), 0.99),  # inside the crowd: IoU = its own area share = 1, ignored
            (1, 1, (320, 320, 40, 40), 0.98),  # a crowd region absorbs any number of detections
            (1, 1, (580, 480, 60, 60), 0.5),  # a quarter inside the crowd: IoU 0.25, a false positive
            (1, 1, (10, 10, 50, 50), 0.4),
            (2, 2, (2, 2, 25, 25), 0.9),  # only a crowd box overlaps: ignored
        ]
    )
    report = check_against_pycocotools(gt, dets)
    assert report.counts.fp == 1  # only the one at score 0.5 (the rest are ignored or below 0.5)


def test_evaluate_crowd_only_category_is_undefined() -> None:
    gt = _gt([(1, 1, (0, 0, 100, 100), {"iscrowd": 1})] + BASE_GT[2:3])
    dets = _dets([(1, 1, (10, 10, 20, 20), 0.9), (1, 2, (200, 50, 120, 80), 0.9)])
    report = check_against_pycocotools(gt, dets)
    assert report.category(1).ap == -1


def test_evaluate_tied_scores_keep_input_order() -> None:
    # Two detections of one ground truth with equal scores: the first in the input takes it (pycocotools' stable
    # sort). Ties across images are broken by image id; within an image by input order.
    gt = _gt([(1, 1, (0, 0, 10, 10)), (2, 1, (0, 0, 10, 10)), (3, 1, (0, 0, 10, 10))])
    rows = [
        (1, 1, (0, 0, 10, 12), 0.5),
        (1, 1, (0, 0, 10, 10), 0.5),
        (3, 1, (5, 5, 10, 10), 0.5),
        (2, 1, (0, 0, 10, 10), 0.5),
        (2, 1, (1, 0, 10, 10), 0.5),
        (3, 1, (0, 0, 11, 10), 0.5),
    ]
    check_against_pycocotools(
        _gt([(1, 1, (0, 0, 10, 10)), (2, 1, (0, 0, 10, 10)), (3, 1, (0, 0, 10, 10))]), _dets(rows)
    )
    check_against_pycocotools(gt, _dets(rows[::-1]))
    rng = np.random.default_rng(3)
    many = [(int(rng.integers(1, 4)), 1, tuple(rng.uniform(0, 10, 2).tolist() + [10, 10]), 0.5) for _ in range(60)]
    check_against_pycocotools(gt, _dets(many))


def test_evaluate_more_than_100_detections_per_image() -> None:
    rng = np.random.default_rng(5)
    boxes = [(float(x), float(y), 20.0, 20.0) for x, y in rng.uniform(0, 200, (40, 2))]
    gt = _gt([(1, 1, b) for b in boxes] + [(2, 2, b) for b in boxes[:5]])
    rows = [
        (1, 1, (b[0] + rng.normal(0, 3), b[1] + rng.normal(0, 3), 20, 20), float(rng.random()))
        for b in boxes
        for _ in range(6)
    ]  # 240 detections on image 1
    rows += [(2, 2, (float(x), float(y), 20, 20), float(s)) for x, y, s in rng.uniform(0, 1, (150, 3)) * 200]
    report = check_against_pycocotools(gt, _dets(rows))
    assert report.num_detections == 390
    check_against_pycocotools(gt, _dets(rows), max_dets=[5, 50, 300])


def test_evaluate_zero_area_and_subpixel_boxes() -> None:
    gt = _gt(
        [
            (1, 1, (10, 10, 0, 20)),
            (1, 1, (30, 30, 0.4, 0.6)),
            (1, 2, (50, 50, 0.3, 0.3)),
            (2, 1, (0, 0, 0, 0)),
            (2, 2, (5, 5, 10, 10)),
        ]
    )
    dets = _dets(
        [
            (1, 1, (10, 10, 0, 20), 0.9),
            (1, 1, (30.05, 30.1, 0.4, 0.5), 0.8),
            (1, 2, (50, 50, 0.3, 0.3), 0.7),
            (2, 1, (0, 0, 0, 0), 0.6),
            (2, 2, (5, 5, 10, 0), 0.5),
            (2, 2, (5, 5, 0.5, 0.5), 0.4),
        ]
    )
    check_against_pycocotools(gt, dets)


def test_evaluate_iou_exactly_at_threshold() -> None:
    gt = _gt([(1, 1, (0, 0, 10, 10)), (2, 1, (0, 0, 10, 10)), (3, 1, (0, 0, 16, 10)), (3, 2, (0, 0, 10, 10))])
    # IoU 100/200 = 0.5 exactly, 75/100 = 0.75 exactly, 1.0 exactly, and 1 - 5e-11: pycocotools caps every
    # threshold at 1 - 1e-10, so at threshold 1.0 the last one still matches.
    dets = _dets(
        [
            (1, 1, (0, 0, 10, 20), 0.9),
            (2, 1, (0, 0, 7.5, 10), 0.8),
            (3, 1, (0, 0, 16, 10), 0.7),
            (3, 2, (0, 0, 10, 10 * (1 - 5e-11)), 0.6),
        ]
    )
    check_against_pycocotools(gt, dets)
    report = check_against_pycocotools(gt, dets, iou_thresholds=[0.5, 0.75, 1.0])
    assert report.category(1).ap50 == pytest.approx(1.0)
    assert report.category(2).ap == pytest.approx(1.0)  # matched at all three thresholds


def test_evaluate_non_default_iou_thresholds_and_max_dets() -> None:
    rng = np.random.default_rng(11)
    gt, results, _ = random_case(rng)
    while not results:
        gt, results, _ = random_case(rng)
    check_against_pycocotools(gt, results, iou_thresholds=[0.1, 0.3, 0.5, 0.7])
    check_against_pycocotools(gt, results, iou_thresholds=[0.05])
    check_against_pycocotools(gt, results, max_dets=[2, 5, 20])
    report = check_against_pycocotools(gt, results, max_dets=[10, 50, 200])
    assert report.stats[0] == -1.0  # pycocotools looks up maxDets=100 by value for the first statistic
    check_against_pycocotools(gt, results, max_dets=[1, 10, 100, 1000])


def test_evaluate_custom_recall_thresholds() -> None:
    rng = np.random.default_rng(17)
    for _ in range(5):
        gt, results, _ = random_case(rng)
        check_against_pycocotools(gt, results, recall_thresholds=np.linspace(0, 1, 11).tolist())
        check_against_pycocotools(gt, results, recall_thresholds=[0.25, 0.5, 0.9])


def test_evaluate_area_ranges_use_the_area_field() -> None:
    # A large box whose `area` field says small counts as small (COCO's area is the mask's).
    gt = _gt([(1, 1, (0, 0, 200, 200), {"area": 500.0}), (1, 1, (300, 300, 10, 10), {"area": 20000.0})])
    dets = _dets([(1, 1, (0, 0, 200, 200), 0.9), (1, 1, (300, 300, 10, 10), 0.8), (1, 1, (500, 500, 5, 5), 0.7)])
    report = check_against_pycocotools(gt, dets)
    assert report.summary["AP_small"] > 0 and report.summary["AP_large"] > 0
    check_against_pycocotools(gt, dets, area_ranges=[("all", 0, 1e10), ("tiny", 0, 600), ("huge", 10000, 1e10)])


def test_evaluate_category_subset() -> None:
    rng = np.random.default_rng(13)
    gt, results, _ = random_case(rng)
    report = check_against_pycocotools(gt, results, categories=[1])
    assert [c.id for c in report.categories] == [1]
    gt_named = {**gt, "categories": [{"id": c["id"], "name": f"name{c['id']}"} for c in gt["categories"]]}
    assert evaluate(gt_named, results, categories=["name1"], allow_empty=True).stats == report.stats


def test_evaluate_unusual_ids_and_order() -> None:
    gt = _gt(
        [(30, 7, (0, 0, 10, 10)), (0, 3, (5, 5, 10, 10)), (12, 11, (1, 1, 5, 5)), (0, 7, (20, 20, 9, 9))],
        images=(30, 0, 12),
        categories=(11, 3, 7),
    )
    dets = _dets(
        [
            (12, 11, (1, 1, 5, 6), 0.4),
            (0, 7, (20, 20, 9, 9), 0.6),
            (0, 3, (5, 5, 10, 10), 0.9),
            (30, 7, (0, 1, 10, 10), 0.5),
            (30, 3, (0, 0, 10, 10), 0.8),
        ]
    )
    report = check_against_pycocotools(gt, dets)
    assert [c.id for c in report.categories] == [3, 7, 11]


def test_evaluate_no_detections_and_no_ground_truth() -> None:
    check_against_pycocotools(_gt(BASE_GT), [])
    report = check_against_pycocotools(_gt([]), _dets([(1, 1, (0, 0, 5, 5), 0.9)]))
    assert report.stats == (-1.0,) * 12


def test_evaluate_annotation_id_zero_quirk_is_matched_and_warned() -> None:
    gt = _gt(BASE_GT)
    for a in gt["annotations"]:
        a["id"] -= 1  # ids 0..4: the detection matched to id 0 counts as a false positive in pycocotools
    dets = _dets([(1, 1, (10, 10, 50, 50), 0.9), (1, 1, (100, 100, 20, 20), 0.8), (2, 2, (40, 40, 200, 150), 0.7)])
    with pytest.warns(PointglipWarning, match=r"annotations\[0\]\.id is 0"):
        report = check_against_pycocotools(gt, dets)
    assert report.category(1).counts.fp == 1


def test_evaluate_duplicate_identical_detections() -> None:
    gt = _gt(BASE_GT)
    dets = _dets([(1, 1, (10, 10, 50, 50), 0.9)] * 5 + [(2, 2, (40, 40, 200, 150), 0.9)] * 3)
    report = check_against_pycocotools(gt, dets)
    assert report.category(1).counts.tp == 1 and report.category(1).counts.fp == 4


# --- property test: hypothesis draws tiny adversarial cases ---------------------------------------------------

_coord = st.sampled_from([0.0, 0.5, 1.0, 2.0, 5.0, 7.5, 10.0, 15.0])
_size = st.sampled_from([0.0, 0.3, 1.0, 2.5, 5.0, 10.0, 20.0])
_box = st.tuples(_coord, _coord, _size, _size)


@settings(max_examples=150, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(
    gts=st.lists(
        st.tuples(
            st.integers(1, 3), st.integers(1, 2), _box, st.booleans(), st.sampled_from([1.0, 50.0, 2000.0, 20000.0])
        ),
        max_size=10,
    ),
    dets=st.lists(
        st.tuples(st.integers(1, 3), st.integers(1, 2), _box, st.sampled_from([0.1, 0.5, 0.5, 0.9, 1.0])), max_size=25
    ),
)
def test_evaluate_property_tiny_adversarial_cases(gts, dets) -> None:
    gt = _gt(
        [(img, cat, box, {"iscrowd": int(crowd), "area": area}) for img, cat, box, crowd, area in gts],
        categories=(1, 2),
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PointglipWarning)
        check_against_pycocotools(gt, _dets(dets))
