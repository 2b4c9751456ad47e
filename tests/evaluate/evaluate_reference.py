"""pycocotools as the reference for the differential tests, and the seeded random cases they run on."""

from __future__ import annotations

import contextlib
import copy
import io
from dataclasses import dataclass
from typing import Any

import numpy as np
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

from pointglip_data.evaluate import EvalReport, evaluate
from pointglip_data.evaluate.synthetic import SyntheticSpec, make_case


@dataclass
class Reference:
    """What pycocotools computes: the 12 stats and its eval arrays, plus the COCOeval object for the rest."""

    stats: np.ndarray
    precision: np.ndarray
    recall: np.ndarray
    scores: np.ndarray
    coco_eval: COCOeval


def pycocotools_eval(
    gt: dict[str, Any],
    results: list[dict[str, Any]],
    *,
    iou_thresholds: list[float] | None = None,
    max_dets: list[int] | None = None,
    categories: list[int] | None = None,
    area_ranges: list[tuple[str, float, float]] | None = None,
    recall_thresholds: list[float] | None = None,
) -> Reference:
    """Run COCOeval (iouType bbox) on deep copies (pycocotools mutates its inputs), printing nothing."""
    with contextlib.redirect_stdout(io.StringIO()):
        coco_gt = COCO()
        coco_gt.dataset = copy.deepcopy(gt)
        coco_gt.createIndex()
        coco_dt = coco_gt.loadRes(copy.deepcopy(results)) if results else _empty_results(coco_gt)
        e = COCOeval(coco_gt, coco_dt, "bbox")
        if iou_thresholds is not None:
            e.params.iouThrs = np.array(iou_thresholds, dtype=np.float64)
        if max_dets is not None:
            e.params.maxDets = list(max_dets)
        if categories is not None:
            e.params.catIds = list(categories)
        if recall_thresholds is not None:
            e.params.recThrs = np.array(recall_thresholds, dtype=np.float64)
        if area_ranges is not None:
            e.params.areaRng = [[lo, hi] for _, lo, hi in area_ranges]
            e.params.areaRngLbl = [label for label, _, _ in area_ranges]
        e.evaluate()
        e.accumulate()
        e.summarize()
    return Reference(
        stats=np.asarray(e.stats, dtype=np.float64),
        precision=e.eval["precision"],
        recall=e.eval["recall"],
        scores=e.eval["scores"],
        coco_eval=e,
    )


def _empty_results(coco_gt: COCO) -> COCO:
    # loadRes indexes results[0]; an empty result set is built directly, as loadRes would have built it.
    res = COCO()
    res.dataset = {
        "images": list(coco_gt.dataset["images"]),
        "categories": copy.deepcopy(coco_gt.dataset["categories"]),
        "annotations": [],
    }
    res.createIndex()
    return res


def per_class_ap(
    precision: np.ndarray, k: int, t: slice | int = slice(None), area: int = 0, max_det: int = -1
) -> float:
    """The usual per-class AP from pycocotools' precision array: mean of the defined values of category k."""
    s = precision[t, :, k, area, max_det]
    defined = s[s > -1]
    return -1.0 if defined.size == 0 else float(np.mean(defined))


def assert_identical(report: EvalReport, ref: Reference) -> None:
    """Every number equal to pycocotools': arrays bit for bit, stats and per-class AP within 1e-12."""
    np.testing.assert_array_equal(report.precision, ref.precision)
    np.testing.assert_array_equal(report.recall, ref.recall)
    np.testing.assert_array_equal(report.scores, ref.scores)
    np.testing.assert_allclose(np.array(report.stats), ref.stats, rtol=0, atol=1e-12)
    p = ref.coco_eval.params
    t50 = np.flatnonzero(np.asarray(p.iouThrs) == 0.5)
    for k, cat in enumerate(report.categories):
        assert cat.id == p.catIds[k]
        m100 = [i for i, m in enumerate(p.maxDets) if m == 100]
        expected_ap = per_class_ap(ref.precision, k, max_det=m100[0]) if m100 else -1.0
        assert abs(cat.ap - expected_ap) <= 1e-12, (cat.name, cat.ap, expected_ap)
        expected_ap50 = per_class_ap(ref.precision, k, t=t50[0], max_det=2) if t50.size else -1.0
        assert abs(cat.ap50 - expected_ap50) <= 1e-12, (cat.name, cat.ap50, expected_ap50)


def reference_counts(ref: Reference, iou: float, score_threshold: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(K,) TP, FP, FN per category read off pycocotools' evalImgs at IoU `iou`, area 'all', the largest maxDet."""
    e = ref.coco_eval
    p = e.params
    t = int(np.flatnonzero(np.asarray(p.iouThrs) == iou)[0])
    num_k, num_a, num_i = len(p.catIds), len(p.areaRng), len(p.imgIds)
    tp, fp, fn = np.zeros(num_k, int), np.zeros(num_k, int), np.zeros(num_k, int)
    for k in range(num_k):
        for i in range(num_i):
            img = e.evalImgs[k * num_a * num_i + i]  # area range 0
            if img is None:
                continue
            scores = np.asarray(img["dtScores"])
            counted = (scores >= score_threshold) & ~img["dtIgnore"][t].astype(bool)
            matched = img["dtMatches"][t] > 0
            tp[k] += int((counted & matched).sum())
            fp[k] += int((counted & ~matched).sum())
            fn[k] += int((np.asarray(img["gtIgnore"]) == 0).sum())
        fn[k] -= tp[k]
    return tp, fp, fn


def random_case(rng: np.random.Generator) -> tuple[dict[str, Any], list[dict[str, Any]], dict[str, Any]]:
    """A small random case (sizes, crowd rate, ties, degenerate boxes drawn from rng) and evaluate() keywords."""
    spec = SyntheticSpec(
        num_images=int(rng.integers(1, 7)),
        num_categories=int(rng.integers(1, 5)),
        gt_per_image=float(rng.uniform(0, 12)),
        dets_per_image=float(rng.choice([rng.uniform(0, 30), rng.uniform(80, 160)], p=[0.8, 0.2])),
        crowd=float(rng.choice([0.0, 0.1, 0.3])),
        wrong_class=float(rng.uniform(0, 0.4)),
        random_dets=float(rng.uniform(0, 0.6)),
        score_decimals=int(rng.integers(0, 4)),
        zero_area=float(rng.choice([0.0, 0.05])),
        subpixel=float(rng.choice([0.0, 0.05])),
        area_jitter=float(rng.uniform(0, 0.6)),
        first_image_id=int(rng.integers(0, 50)),
    )
    gt, results = make_case(spec, rng)
    kwargs: dict[str, Any] = {}
    if rng.random() < 0.3:
        ious = np.round(np.sort(rng.uniform(0.05, 1.0, int(rng.integers(1, 5)))), 3).tolist()
        kwargs["iou_thresholds"] = ious + [0.5, 0.75] if rng.random() < 0.5 else ious
    if rng.random() < 0.3:
        caps = sorted({int(v) for v in rng.integers(1, 130, 3)})
        kwargs["max_dets"] = caps if len(caps) == 3 else [1, 10, 100]
    if rng.random() < 0.2 and spec.num_categories > 1:
        kwargs["categories"] = sorted({int(c) for c in rng.integers(1, spec.num_categories + 1, 2)})
    return gt, results, kwargs


def check_against_pycocotools(gt: dict[str, Any], results: list[dict[str, Any]], **kwargs: Any) -> EvalReport:
    """evaluate() and pycocotools on the same inputs and settings; assert identical; return our report."""
    report = evaluate(gt, results, allow_empty=True, **kwargs)
    ref = pycocotools_eval(
        gt,
        results,
        iou_thresholds=kwargs.get("iou_thresholds"),
        max_dets=kwargs.get("max_dets"),
        categories=kwargs.get("categories"),
        area_ranges=kwargs.get("area_ranges"),
        recall_thresholds=kwargs.get("recall_thresholds"),
    )
    assert_identical(report, ref)
    return report
