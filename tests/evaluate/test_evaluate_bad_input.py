"""Bad input: each a one-line error naming the entry (index and field) and an exit code; --skip-invalid drops bad
results with a count; and pycocotools' own behaviour for the same inputs, as docs/evaluate.md describes it."""

from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest
from evaluate_reference import pycocotools_eval

from pointglip_data.errors import CocoFormatError, OutputError, UsageError
from pointglip_data.evaluate import evaluate, load_detections, load_ground_truth

GT = {
    "images": [{"id": 1, "file_name": "a.jpg"}, {"id": 2, "file_name": "b.jpg"}],
    "categories": [{"id": 1, "name": "car"}, {"id": 2, "name": "traffic cone"}],
    "annotations": [
        {"id": 1, "image_id": 1, "category_id": 1, "bbox": [10, 10, 20, 20], "area": 400, "iscrowd": 0},
        {"id": 2, "image_id": 2, "category_id": 2, "bbox": [30, 30, 20, 20], "area": 400, "iscrowd": 0},
    ],
}
GOOD = [
    {"image_id": 1, "category_id": 1, "bbox": [10, 10, 20, 20], "score": 0.9},
    {"image_id": 2, "category_id": 2, "bbox": [31, 30, 20, 20], "score": 0.8},
    {"image_id": 2, "category_id": 1, "bbox": [0, 0, 5, 5], "score": 0.3},
]


def _results(index: int | None = None, drop: str | None = None, **changes):
    res = copy.deepcopy(GOOD)
    if index is not None:
        res[index].update(changes)
        if drop:
            del res[index][drop]
    return res


def _gt(**changes):
    gt = copy.deepcopy(GT)
    gt.update(changes)
    return gt


def _write(tmp_path, name, obj) -> str:
    path = tmp_path / name
    path.write_text(json.dumps(obj))  # Python's json writes NaN / Infinity for non-finite floats, as users' tools do
    return str(path)


# (results, expected message after "<file>"), all exit code 4 (CocoFormatError).
RESULT_CASES = {
    "unknown image": (_results(1, image_id=99), "[1].image_id: 99 is not an image of the ground truth"),
    "unknown category": (_results(2, category_id=7), "[2].category_id: 7 is not a category of the ground truth"),
    "NaN score": (_results(0, score=math.nan), "[0].score: NaN is not a finite number"),
    "infinite score": (_results(1, score=-math.inf), "[1].score: -inf is not a finite number"),
    "NaN coordinate": (_results(1, bbox=[math.nan, 30, 20, 20]), "[1].bbox: x = NaN is not a finite number"),
    "infinite coordinate": (_results(2, bbox=[0, 0, math.inf, 5]), "[2].bbox: w = inf is not a finite number"),
    "negative width": (_results(1, bbox=[51, 30, -20, 20]), "[1].bbox: negative width or height (w=-20, h=20)"),
    "negative height": (_results(0, bbox=[10, 10, 20, -0.5]), "[0].bbox: negative width or height (w=20, h=-0.5)"),
    "missing score": (_results(1, drop="score"), "[1].score: missing"),
    "missing bbox": (_results(0, drop="bbox"), "[0].bbox: missing"),
    "missing image_id": (_results(2, drop="image_id"), "[2].image_id: missing"),
    "missing category_id": (_results(1, drop="category_id"), "[1].category_id: missing"),
    "string score": (_results(1, score="0.8"), "[1].score: '0.8' is a string, not a number"),
    "null score": (_results(2, score=None), "[2].score: null is not a number"),
    "bbox of 3 values": (_results(1, bbox=[31, 30, 20]), "[1].bbox: 3 values, expected 4 [x, y, w, h]"),
    "fractional image id": (_results(1, image_id=1.5), "[1].image_id: 1.5 is not an integer"),
    "entry not an object": (GOOD[:1] + [[2, 2, [31, 30, 20, 20], 0.8]], "[1]: the entry is a list, not an object"),
    "empty list": ([], ": the results are empty (no detections to evaluate)"),
    "an object, not a list": (
        {"annotations": GOOD},
        ": expected a COCO results list of {image_id, category_id, bbox, "
        "score} objects, got an object (a COCO ground-truth file?)",
    ),
}


@pytest.mark.parametrize("case", list(RESULT_CASES))
def test_evaluate_bad_results_cli_message_and_exit_code(cli, tmp_path, case: str) -> None:
    results, message = RESULT_CASES[case]
    gt_path, res_path = _write(tmp_path, "gt.json", GT), _write(tmp_path, "dets.json", results)
    r = cli("evaluate", "--gt", gt_path, "--results", res_path, "--out", tmp_path / "report")
    assert r.code == CocoFormatError.exit_code
    assert r.err.startswith(f"error: {res_path}{message}"), r.err
    assert r.err.count("\n") == 1 and "Traceback" not in r.err
    assert not (tmp_path / "report").exists()  # nothing half-written


@pytest.mark.parametrize("case", [c for c in RESULT_CASES if c not in ("empty list", "an object, not a list")])
def test_evaluate_bad_results_python_api_names_the_entry(case: str) -> None:
    results, message = RESULT_CASES[case]
    with pytest.raises(CocoFormatError) as exc:
        evaluate(GT, results)
    assert str(exc.value).startswith(f"results{message}")


GT_CASES = {
    "a list, not an object": ([GT], "expected a COCO object with images, annotations and categories, got list"),
    "images not a list": (_gt(images=None), "'images' is NoneType, expected a list"),
    "missing images": (
        {k: v for k, v in GT.items() if k != "images"},
        "not a COCO ground-truth file (no 'images' list)",
    ),
    "missing categories": (
        {k: v for k, v in GT.items() if k != "categories"},
        "not a COCO ground-truth file (no 'categories' list)",
    ),
    "annotation without area": (
        _gt(annotations=[GT["annotations"][0], {k: v for k, v in GT["annotations"][1].items() if k != "area"}]),
        "annotations[1].area: missing",
    ),
    "annotation on an unknown image": (
        _gt(annotations=[GT["annotations"][0], {**GT["annotations"][1], "image_id": 7}]),
        "annotations[1].image_id: 7 is not the id of any entry in 'images'",
    ),
    "annotation of an unknown category": (
        _gt(annotations=[{**GT["annotations"][0], "category_id": 5}, GT["annotations"][1]]),
        "annotations[0].category_id: 5 is not the id of any entry in 'categories'",
    ),
    "duplicate annotation id": (
        _gt(annotations=[GT["annotations"][0], {**GT["annotations"][1], "id": 1}]),
        "annotations[1].id: duplicate id 1 (also annotations[0])",
    ),
    "duplicate image id": (
        _gt(images=[{"id": 1}, {"id": 2}, {"id": 1}]),
        "images[2].id: duplicate id 1 (also images[0])",
    ),
    "negative box size": (
        _gt(annotations=[GT["annotations"][0], {**GT["annotations"][1], "bbox": [0, 0, -1, 3]}]),
        "annotations[1].bbox: negative width or height (w=-1, h=3)",
    ),
    "NaN area": (
        _gt(annotations=[{**GT["annotations"][0], "area": math.nan}, GT["annotations"][1]]),
        "annotations[0].area: NaN is not a finite number",
    ),
    "iscrowd 2": (
        _gt(annotations=[GT["annotations"][0], {**GT["annotations"][1], "iscrowd": 2}]),
        "annotations[1].iscrowd: 2 is not 0 or 1",
    ),
    "category id a string": (
        _gt(categories=[{"id": "1", "name": "car"}]),
        "categories[0].id: '1' is a string, not a number",
    ),
}


@pytest.mark.parametrize("case", list(GT_CASES))
def test_evaluate_bad_ground_truth_cli_message_and_exit_code(cli, tmp_path, case: str) -> None:
    gt, message = GT_CASES[case]
    gt_path, res_path = _write(tmp_path, "gt.json", gt), _write(tmp_path, "dets.json", GOOD)
    r = cli("evaluate", "--gt", gt_path, "--results", res_path)
    assert r.code == CocoFormatError.exit_code
    assert r.err == f"error: {gt_path}: {message}\n"


def test_evaluate_unreadable_files(cli, tmp_path) -> None:
    gt_path = _write(tmp_path, "gt.json", GT)
    (tmp_path / "broken.json").write_text('[{"image_id": 1,')
    r = cli("evaluate", "--gt", gt_path, "--results", tmp_path / "broken.json")
    assert r.code == 4 and r.err.startswith(f"error: {tmp_path / 'broken.json'}: malformed JSON")
    r = cli("evaluate", "--gt", tmp_path / "nope.json", "--results", gt_path)
    assert r.code == 4 and r.err == f"error: {tmp_path / 'nope.json'}: COCO ground-truth file not found\n"
    r = cli("evaluate", "--gt", gt_path, "--results", tmp_path)
    assert r.code == 4 and "expected a COCO results file, found a folder" in r.err


def test_evaluate_skip_invalid_drops_bad_entries_with_a_count(cli, tmp_path) -> None:
    bad = GOOD + [
        {"image_id": 99, "category_id": 1, "bbox": [0, 0, 1, 1], "score": 0.5},
        {"image_id": 1, "category_id": 1, "bbox": [0, 0, 1, 1]},
        {"image_id": 1, "category_id": 1, "bbox": [0, 0, -1, 1], "score": 0.5},
        {"image_id": 2, "category_id": 2, "bbox": [0, 0, 1, 1], "score": math.nan},
    ]
    gt_path, res_path = _write(tmp_path, "gt.json", GT), _write(tmp_path, "dets.json", bad)
    r = cli("evaluate", "--gt", gt_path, "--results", res_path, "--skip-invalid", "--json")
    assert r.code == 0
    assert r.err == (f"warning: {res_path}: dropped 4 invalid result entries (first: {res_path}[4].score: missing)\n")
    report = json.loads(r.out)
    assert report["inputs"]["num_skipped_invalid"] == 4
    assert report["inputs"]["num_detections"] == 3
    assert report["inputs"]["skipped_examples"][:2] == [
        "[4].score: missing",
        "[5].bbox: negative width or height (w=-1, h=1)",
    ]
    assert (
        report["summary"]
        == json.loads(cli("evaluate", "--gt", gt_path, "--results", _write(tmp_path, "good.json", GOOD), "--json").out)[
            "summary"
        ]
    )
    r = cli("evaluate", "--gt", gt_path, "--results", _write(tmp_path, "all_bad.json", bad[3:]), "--skip-invalid")
    assert r.code == 4 and "no valid detections left after dropping 4 invalid entries" in r.err


def test_evaluate_skip_invalid_in_python_keeps_the_rest() -> None:
    truth = load_ground_truth(GT)
    with pytest.warns(UserWarning, match="dropped 1 invalid"):
        dets = load_detections(_results(1, image_id=42), truth, skip_invalid=True)
    assert dets.num_detections == 2 and dets.num_skipped == 1
    assert dets.skipped_reasons[0].startswith("[1].image_id: 42 is not an image")
    arrays = {
        "image_id": np.array([1, 2]),
        "category_id": np.array([1, 2]),
        "bbox": np.array([[10, 10, 20, 20], [30, 30, 20, 20]], float),
        "score": np.array([0.9, np.nan]),
    }
    with pytest.raises(CocoFormatError, match=r"results\[1\]\.score: NaN is not a finite number"):
        load_detections(arrays, truth)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--categories", "bus"], "unknown category 'bus': "),
        (["--categories", "3"], "unknown category '3': "),
        (["--max-dets", "1,10"], "max_dets must be at least three distinct positive integers"),
        (["--max-dets", "1,ten,100"], "--max-dets: expected a comma list of integers"),
        (["--iou-thresholds", "0.5,1.5"], "iou_thresholds: 1.5 is outside [0.0, 1.0]"),
        (["--iou-thresholds", "half"], "--iou-thresholds: expected a comma list of numbers"),
        (["--count-iou", "2"], "count_iou: 2.0 is outside [0.0, 1.0]"),
    ],
)
def test_evaluate_bad_options_are_usage_errors(cli, tmp_path, args, message) -> None:
    gt_path, res_path = _write(tmp_path, "gt.json", GT), _write(tmp_path, "dets.json", GOOD)
    r = cli("evaluate", "--gt", gt_path, "--results", res_path, *args)
    assert r.code == UsageError.exit_code
    assert r.err.startswith(f"error: {message}"), r.err


def test_evaluate_existing_report_needs_overwrite(cli, tmp_path) -> None:
    gt_path, res_path = _write(tmp_path, "gt.json", GT), _write(tmp_path, "dets.json", GOOD)
    out = tmp_path / "report"
    assert cli("evaluate", "--gt", gt_path, "--results", res_path, "--out", out, "--no-plots", "-q").code == 0
    before = (out / "report.json").read_bytes()
    r = cli("evaluate", "--gt", gt_path, "--results", res_path, "--out", out, "--categories", "car")
    assert r.code == OutputError.exit_code
    assert r.err == f"error: {out}: already holds a report (report.json); pass --overwrite to replace it\n"
    assert (out / "report.json").read_bytes() == before
    r = cli(
        "evaluate", "--gt", gt_path, "--results", res_path, "--out", out, "--categories", "car", "--overwrite", "-q"
    )
    assert r.code == 0 and r.out == ""
    assert json.loads((out / "report.json").read_text())["settings"]["category_ids"] == [1]
    (tmp_path / "file").write_text("x")
    r = cli("evaluate", "--gt", gt_path, "--results", res_path, "--out", tmp_path / "file")
    assert r.code == OutputError.exit_code and "exists and is not a folder" in r.err


# pycocotools' behaviour on the same inputs (docs/evaluate.md, "Bad input"): asserts, crashes or silent acceptance.
PYCOCOTOOLS_BEHAVIOUR = {
    "unknown image": "AssertionError",
    "unknown category": "accepted",  # the detection is silently left out
    "NaN score": "accepted",
    "infinite score": "accepted",
    "NaN coordinate": "accepted",  # and its IoU (NaN) fails every `iou < t` test, so it matches
    "infinite coordinate": "accepted",
    "negative width": "accepted",
    "missing score": "KeyError",
    "missing bbox": "KeyError",  # the first entry decides the result type; then 'id' is missing
    "missing image_id": "KeyError",
    "missing category_id": "KeyError",
    "string score": "TypeError",
    "bbox of 3 values": "IndexError",
    "empty list": "IndexError",
}


def _pycocotools_outcome(gt, results) -> str:
    try:
        pycocotools_eval(gt, results)
    except Exception as exc:  # noqa: BLE001 - the exception type is the observation
        return type(exc).__name__
    return "accepted"


@pytest.mark.parametrize("case", list(PYCOCOTOOLS_BEHAVIOUR))
def test_pycocotools_behaviour_on_bad_results_is_as_documented(case: str) -> None:
    results, _ = RESULT_CASES[case]
    if case == "empty list":
        # loadRes itself indexes results[0] (the reference helper builds empty results around it)
        from pycocotools.coco import COCO

        coco = COCO()
        coco.dataset = copy.deepcopy(GT)
        coco.createIndex()
        with pytest.raises(IndexError):
            coco.loadRes([])
        return
    assert _pycocotools_outcome(GT, results) == PYCOCOTOOLS_BEHAVIOUR[case]


def test_pycocotools_rejects_missing_iscrowd_and_object_results(tmp_path) -> None:
    no_crowd = _gt(annotations=[{k: v for k, v in a.items() if k != "iscrowd"} for a in GT["annotations"]])
    assert _pycocotools_outcome(no_crowd, GOOD) == "KeyError"
    assert evaluate(no_crowd, GOOD).stats == evaluate(GT, GOOD).stats  # ours: a missing iscrowd is 0
    from pycocotools.coco import COCO

    coco = COCO()
    coco.dataset = copy.deepcopy(GT)
    coco.createIndex()
    with pytest.raises(AssertionError, match="results in not an array of objects"):
        coco.loadRes(_write(tmp_path, "obj.json", {"annotations": GOOD}))


def test_pycocotools_nan_box_counts_as_a_match() -> None:
    ref = pycocotools_eval(GT, _results(1, bbox=[math.nan, 30, 20, 20]))
    assert ref.stats[1] == pytest.approx(1.0)  # AP50 perfect although the box is NaN


@pytest.mark.parametrize(
    ("case", "outcome"),
    [
        ("annotation without area", "KeyError"),
        ("annotation on an unknown image", "accepted"),
        ("annotation of an unknown category", "accepted"),
        ("duplicate annotation id", "accepted"),
        ("duplicate image id", "accepted"),
        ("negative box size", "accepted"),
        ("NaN area", "accepted"),
        ("iscrowd 2", "accepted"),
        ("missing categories", "KeyError"),
        ("missing images", "KeyError"),
    ],
)
def test_pycocotools_behaviour_on_bad_ground_truth_is_as_documented(case: str, outcome: str) -> None:
    gt, _ = GT_CASES[case]
    assert _pycocotools_outcome(gt, GOOD) == outcome
