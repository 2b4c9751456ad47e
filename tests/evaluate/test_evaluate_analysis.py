"""`evaluate --analyze`: TIDE's error types and dAPs equal to tidecv 1.0.1 on the same files (differential, 1e-6
in tidecv's percent scale), the confusion matrix and per-image counts consistent with the report's counts, a
hand-made case with one error of each kind, and the CLI's report (schema-valid, report.md sections)."""

from __future__ import annotations

import contextlib
import io
import json

import numpy as np
import pytest

from pointglip_data.evaluate import evaluate
from pointglip_data.evaluate.synthetic import SyntheticSpec, make_case
from pointglip_data.evaluate.tide import MAIN_ERRORS, SPECIAL_ERRORS
from pointglip_data.io.schema import validate


def _write_case(tmp_path, gt, results, rng=None):
    for a in gt["annotations"]:  # tidecv's COCO reader wants a segmentation: the box as a polygon
        x, y, w, h = a["bbox"]
        a["segmentation"] = [[x, y, x + w, y, x + w, y + h, x, y + h]]
    if rng is not None:
        rng.shuffle(gt["images"])  # TIDE walks images in file order, which decides its ties: not id order
    (tmp_path / "gt.json").write_text(json.dumps(gt))
    (tmp_path / "dt.json").write_text(json.dumps(results))
    return tmp_path / "gt.json", tmp_path / "dt.json"


def _tidecv(gt_path, dt_path):
    tidecv = pytest.importorskip("tidecv")
    tide = tidecv.TIDE()
    with contextlib.redirect_stdout(io.StringIO()):
        run = tide.evaluate(tidecv.datasets.COCO(str(gt_path)), tidecv.datasets.COCOResult(str(dt_path)),
                            mode=tidecv.TIDE.BOX)  # fmt: skip
    errors = tide.get_all_errors()
    name = next(iter(errors["main"]))
    counts = {e.short_name: len(v) for e, v in run.error_dict.items()}
    return run.ap, errors["main"][name], errors["special"][name], counts


def _assert_equal_to_tidecv(report, gt_path, dt_path):
    ap, main, special, counts = _tidecv(gt_path, dt_path)
    t = report.analysis.tide
    assert t.ap * 100 == pytest.approx(ap, abs=1e-6)
    for k in MAIN_ERRORS:
        assert t.main[k] * 100 == pytest.approx(main[k], abs=1e-6), k
        assert t.counts[k] == counts[k], k
    for k in SPECIAL_ERRORS:
        assert t.special[k] * 100 == pytest.approx(special[k], abs=1e-6), k


@pytest.mark.parametrize("seed", range(12))
def test_tide_equals_tidecv_on_random_cases(tmp_path, seed):
    r = np.random.default_rng(seed + 1000)
    spec = SyntheticSpec(
        num_images=int(r.integers(2, 20)),
        num_categories=int(r.integers(1, 6)),
        gt_per_image=float(r.choice([0.5, 3, 10])),
        dets_per_image=float(r.choice([5, 60, 140])),  # 140: TIDE's cap of 100 per image binds
        score_decimals=int(r.integers(0, 3)),  # few decimals: many tied scores
        crowd=float(r.choice([0, 0.2])),
        zero_area=0.05,
        image_size=(int(r.choice([60, 1600])), 60),  # a small image: many overlaps and equal IoUs
    )
    gt, results = make_case(spec, r)
    gt_path, dt_path = _write_case(tmp_path, gt, results, r)
    report = evaluate(gt_path, dt_path, analyze=True)
    _assert_equal_to_tidecv(report, gt_path, dt_path)
    plain = evaluate(gt_path, dt_path)
    assert report.stats == plain.stats  # the analysis leaves the COCO numbers alone


def test_tide_equals_tidecv_on_a_larger_case(tmp_path):
    gt, results = make_case(SyntheticSpec(num_images=200), np.random.default_rng(7))
    gt_path, dt_path = _write_case(tmp_path, gt, results)
    _assert_equal_to_tidecv(evaluate(gt_path, dt_path, analyze=True), gt_path, dt_path)


def _box(x, y, w=20.0, h=20.0):
    return [float(x), float(y), w, h]


def test_one_error_of_each_kind(tmp_path):
    """Image 1: a car found (TP), a duplicate, a shifted car (Loc), a truck box called car (Cls), a box on nothing
    (Bkg), a shifted wrong-class box on truck 4 (Both, which fixes nothing: truck 4 is missed); image 2: a missed
    truck."""
    gt = {
        "images": [{"id": 1, "file_name": "a.jpg", "width": 640, "height": 480},
                   {"id": 2, "file_name": "b.jpg", "width": 640, "height": 480}],
        "categories": [{"id": 1, "name": "car"}, {"id": 2, "name": "truck"}],
        "annotations": [
            {"id": 1, "image_id": 1, "category_id": 1, "bbox": _box(0, 0), "area": 400, "iscrowd": 0},
            {"id": 2, "image_id": 1, "category_id": 1, "bbox": _box(100, 0), "area": 400, "iscrowd": 0},
            {"id": 3, "image_id": 1, "category_id": 2, "bbox": _box(200, 0), "area": 400, "iscrowd": 0},
            {"id": 4, "image_id": 1, "category_id": 2, "bbox": _box(300, 0), "area": 400, "iscrowd": 0},
            {"id": 5, "image_id": 2, "category_id": 2, "bbox": _box(0, 0), "area": 400, "iscrowd": 0},
        ],
    }  # fmt: skip
    results = [
        {"image_id": 1, "category_id": 1, "bbox": _box(0, 0), "score": 0.9},  # TP
        {"image_id": 1, "category_id": 1, "bbox": _box(1, 0), "score": 0.8},  # duplicate of the TP
        {"image_id": 1, "category_id": 1, "bbox": _box(112, 0), "score": 0.7},  # IoU 0.25 with car 2: Loc
        {"image_id": 1, "category_id": 1, "bbox": _box(200, 0), "score": 0.6},  # on the truck: Cls
        {"image_id": 1, "category_id": 2, "bbox": _box(500, 300), "score": 0.5},  # on nothing: Bkg
        {"image_id": 1, "category_id": 1, "bbox": _box(312, 0), "score": 0.4},  # shifted, on a truck: Both
    ]
    gt_path, dt_path = _write_case(tmp_path, gt, results)
    report = evaluate(gt_path, dt_path, analyze=True, score_threshold=0.0)
    t = report.analysis.tide
    assert t.counts == {"Cls": 1, "Loc": 1, "Both": 1, "Dupe": 1, "Bkg": 1, "Miss": 2}
    _assert_equal_to_tidecv(report, gt_path, dt_path)
    c = report.analysis.confusion
    assert c.labels == ("car", "truck", "background")
    # car: 1 TP, car 2 missed (the Loc box is under the IoU); truck 1 detected as car; truck 4 and 5 missed.
    assert c.counts.tolist() == [[1, 0, 1], [1, 0, 2], [3, 1, 0]]
    im = report.analysis.images
    assert im.tp.tolist() == [1, 0] and im.fp.tolist() == [5, 0] and im.fn.tolist() == [3, 1]
    assert im.worst(5).tolist() == [0, 1]


def test_confusion_and_images_agree_with_the_counts(tmp_path):
    gt, results = make_case(SyntheticSpec(num_images=40, crowd=0.05), np.random.default_rng(5))
    report = evaluate(gt, results, analyze=True)
    m = report.analysis.confusion.counts
    k = len(report.categories)
    assert m.shape == (k + 1, k + 1) and m[k, k] == 0
    assert m[:k].sum(axis=1).tolist() == [c.counts.tp + c.counts.fn for c in report.categories]
    assert m[:, :k].sum(axis=0).tolist() == [c.counts.tp + c.counts.fp for c in report.categories]
    assert np.diag(m)[:k].tolist() == [c.counts.tp for c in report.categories]
    assert m[:k, :k].sum() - np.trace(m[:k, :k]) > 0  # the synthetic set has wrong-class detections
    im = report.analysis.images
    assert (im.tp.sum(), im.fp.sum(), im.fn.sum()) == (report.counts.tp, report.counts.fp, report.counts.fn)


def test_cli_analyze_writes_the_sections(cli, tmp_path):
    gt, results = make_case(SyntheticSpec(num_images=10, num_categories=3), np.random.default_rng(2))
    gt_path, dt_path = _write_case(tmp_path, gt, results)
    res = cli("evaluate", "--gt", gt_path, "--results", dt_path, "--analyze", "--out", tmp_path / "rep", "--no-plots")
    assert res.code == 0, res.err
    assert "TIDE error types" in res.out and "worst images" in res.out
    data = json.loads((tmp_path / "rep" / "report.json").read_text())
    validate(data, "report")
    assert set(data["analysis"]) == {"tide", "confusion", "images"}
    assert list(data["analysis"]["tide"]["main"]) == list(MAIN_ERRORS)
    md = (tmp_path / "rep" / "report.md").read_text()
    for title in ("## Error analysis (TIDE)", "## Confusion matrix", "## Worst images"):
        assert title in md
    plain = cli("evaluate", "--gt", gt_path, "--results", dt_path, "--json")
    assert "analysis" not in json.loads(plain.out)


def test_tide_ap_against_coco_ap50_issue_28(tmp_path):
    """Without crowd regions, caps that bind or tied IoUs, TIDE's AP is COCO's AP50; a class with detections but no
    ground truth scores 0 in TIDE's mean and is left out of COCO's (tidecv issue #28)."""
    gt, results = make_case(SyntheticSpec(num_images=30, num_categories=4, crowd=0.0, dets_per_image=30),
                            np.random.default_rng(11))  # fmt: skip
    report = evaluate(gt, results, analyze=True)
    assert report.analysis.tide.ap == pytest.approx(report.ap50, abs=1e-12)
    gt["categories"].append({"id": 5, "name": "unseen", "supercategory": "thing"})
    extra = [{"image_id": 1, "category_id": 5, "bbox": [1.0, 1.0, 5.0, 5.0], "score": 0.1}]
    report = evaluate(gt, results + extra, analyze=True)
    assert report.analysis.tide.ap == pytest.approx(report.ap50 * 4 / 5, abs=1e-12)
