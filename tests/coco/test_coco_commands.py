"""One COCO layer: the same malformed file gives the same one-line error and exit code in every command that reads
COCO (evaluate --gt / --results, fewshot, train --train / --val, detect --images) and in every library reader."""

from __future__ import annotations

import copy
import importlib.util
import json
import math

import pytest

from pointglip_data.errors import CocoFormatError

HAS_DETECTOR = all(importlib.util.find_spec(m) is not None for m in ("torch", "cv2"))

GT = {
    "images": [
        {"id": 1, "file_name": "a.png", "width": 32, "height": 32},
        {"id": 2, "file_name": "b.png", "width": 32, "height": 32},
        {"id": 3, "file_name": "c.png", "width": 32, "height": 32},
    ],
    "categories": [{"id": 1, "name": "car"}, {"id": 2, "name": "traffic cone"}],
    "annotations": [
        {"id": 1, "image_id": 1, "category_id": 1, "bbox": [1, 1, 20, 20], "area": 400, "iscrowd": 0},
        {"id": 2, "image_id": 2, "category_id": 2, "bbox": [3, 3, 9, 9], "area": 81, "iscrowd": 0},
        {"id": 3, "image_id": 3, "category_id": 1, "bbox": [4, 4, 8, 8], "area": 64, "iscrowd": 0},
    ],
}
RESULTS = [
    {"image_id": 1, "category_id": 1, "bbox": [1, 1, 20, 20], "score": 0.9},
    {"image_id": 2, "category_id": 2, "bbox": [3, 3, 9, 9], "score": 0.8},
]


def _gt(table: str | None = None, index: int = 0, drop: str | None = None, **changes):
    gt = copy.deepcopy(GT)
    if table is not None:
        gt[table][index].update(changes)
        if drop:
            del gt[table][index][drop]
    return gt


def _results(index: int, **changes):
    res = copy.deepcopy(RESULTS)
    res[index].update(changes)
    return res


# (file content, message after "<path>: "); every case is CocoFormatError, exit 4.
GT_CASES = {
    "duplicate image id": (_gt("images", 2, id=1), "images[2].id: duplicate id 1 (also images[0])"),
    "duplicate annotation id": (_gt("annotations", 1, id=1), "annotations[1].id: duplicate id 1 (also annotations[0])"),
    "annotation without an id": (_gt("annotations", 0, drop="id"), "annotations[0].id: missing"),
    "boolean image id": (_gt("images", 0, id=True), "images[0].id: True is a boolean, not a number"),
    "boolean image_id": (
        _gt("annotations", 0, image_id=True),
        "annotations[0].image_id: True is a boolean, not a number",
    ),
    "boolean category_id": (
        _gt("annotations", 2, category_id=True),
        "annotations[2].category_id: True is a boolean, not a number",
    ),
    "id written as a float": (_gt("images", 1, id=2.0), "images[1].id: 2.0 is not an integer"),
    "category id a string": (_gt("categories", 0, id="1"), "categories[0].id: '1' is a string, not a number"),
    "negative box width": (
        _gt("annotations", 1, bbox=[3, 3, -9, 9]),
        "annotations[1].bbox: negative width or height (w=-9, h=9)",
    ),
    "NaN box coordinate": (
        _gt("annotations", 0, bbox=[math.nan, 1, 2, 2]),
        "annotations[0].bbox: x = NaN is not a finite number",
    ),
    "box of 3 values": (
        _gt("annotations", 2, bbox=[1, 2, 3]),
        "annotations[2].bbox: 3 values, expected 4 [x, y, w, h]",
    ),
    "iscrowd 2": (_gt("annotations", 1, iscrowd=2), "annotations[1].iscrowd: 2 is not 0 or 1"),
    "iscrowd a boolean": (
        _gt("annotations", 1, iscrowd=False),
        "annotations[1].iscrowd: False is a boolean, not a number",
    ),
    "area missing": (_gt("annotations", 0, drop="area"), "annotations[0].area: missing"),
    "negative area": (_gt("annotations", 2, area=-1), "annotations[2].area: -1.0 is negative"),
    "unknown image": (
        _gt("annotations", 1, image_id=9),
        "annotations[1].image_id: 9 is not the id of any entry in 'images'",
    ),
    "unknown category": (
        _gt("annotations", 0, category_id=5),
        "annotations[0].category_id: 5 is not the id of any entry in 'categories'",
    ),
    "unnamed category": (_gt("categories", 1, name=""), "categories[1].name: '' is empty, expected a name"),
    "two categories, one name": (
        _gt("categories", 1, name="car"),
        "categories[1].name: 'car' is also categories[0].name",
    ),
    "zero width image": (_gt("images", 0, width=0), "images[0].width: 0 is not a positive number of pixels"),
    "negative height image": (_gt("images", 2, height=-5), "images[2].height: -5 is not a positive number of pixels"),
    "file name a number": (_gt("images", 1, file_name=7), "images[1].file_name: 7 is an integer, not a string"),
    "entry not an object": (
        {**GT, "images": [GT["images"][0], [2, "b.png"]]},
        "images[1]: the entry is a list, not an object",
    ),
    "no annotations list": (
        {k: v for k, v in GT.items() if k != "annotations"},
        "not a COCO ground-truth file (no 'annotations' list)",
    ),
    "top level a list": ([GT], "expected a COCO object with images, annotations and categories, got list"),
}

RESULT_CASES = {
    "boolean category_id": (_results(1, category_id=True), "[1].category_id: True is a boolean, not a number"),
    "boolean image_id": (_results(0, image_id=False), "[0].image_id: False is a boolean, not a number"),
    "boolean score": (_results(0, score=True), "[0].score: True is a boolean, not a number"),
    "negative width": (_results(1, bbox=[3, 3, -1, 9]), "[1].bbox: negative width or height (w=-1, h=9)"),
}


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    """A valid COCO file with its images on disk, and valid results for it."""
    root = tmp_path_factory.mktemp("good")
    if HAS_DETECTOR:
        import cv2
        import numpy as np

        for im in GT["images"]:
            cv2.imwrite(str(root / im["file_name"]), np.full((32, 32, 3), 128, np.uint8))
    (root / "gt.json").write_text(json.dumps(GT))
    (root / "dets.json").write_text(json.dumps(RESULTS))
    return root


def _commands(bad, good, out):
    """Every command that reads a COCO ground-truth file, with `bad` in the place of that file."""
    yield "evaluate --gt", ("evaluate", "--gt", bad, "--results", good / "dets.json", "--out", out)
    yield "fewshot", ("fewshot", bad, "--out", out, "--shots", "1")
    if HAS_DETECTOR:
        tiny = ("--epochs", "1", "--threads", "1")
        yield (
            "train --train",
            ("train", "--train", bad, "--val", good / "gt.json", "--images", good, "--out", out, *tiny),
        )
        yield "train --val", ("train", "--train", good / "gt.json", "--val", bad, "--images", good, "--out", out, *tiny)
        yield "detect --images", ("detect", "--images", bad, "--backend", "random-boxes", "--out", out / "d.json")


@pytest.mark.parametrize("case", list(GT_CASES))
def test_every_command_gives_the_same_error_for_a_malformed_ground_truth(cli, tmp_path, good, case):
    content, message = GT_CASES[case]
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(content))  # Python's json writes NaN as users' tools do
    ran = []
    for label, args in _commands(bad, good, tmp_path / "out"):
        r = cli(*args)
        assert r.code == CocoFormatError.exit_code, (label, r.code, r.err)
        assert r.err == f"error: {bad}: {message}\n", (label, r.err)
        assert not (tmp_path / "out").exists(), label
        ran.append(label)
    assert len(ran) == (5 if HAS_DETECTOR else 2)


@pytest.mark.parametrize("case", list(GT_CASES))
def test_every_library_reader_gives_the_same_error(tmp_path, case):
    from pointglip_data.coco import load_dataset
    from pointglip_data.evaluate import load_ground_truth
    from pointglip_data.fewshot import load_coco

    content, message = GT_CASES[case]
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(content))
    readers = [load_dataset, load_ground_truth, load_coco]
    if HAS_DETECTOR:
        from pointglip_data.detector.data import load_coco as detector_load_coco

        readers.append(lambda p: detector_load_coco(p, check_files=False))
    for read in readers:
        with pytest.raises(CocoFormatError) as exc:
            read(bad)
        assert str(exc.value) == f"{bad}: {message}"


@pytest.mark.parametrize("case", list(RESULT_CASES))
def test_malformed_results_give_one_line_in_evaluate(cli, tmp_path, good, case):
    content, message = RESULT_CASES[case]
    bad = tmp_path / "dets.json"
    bad.write_text(json.dumps(content))
    r = cli("evaluate", "--gt", good / "gt.json", "--results", bad, "--out", tmp_path / "out")
    assert r.code == CocoFormatError.exit_code
    assert r.err == f"error: {bad}{message}\n"
    assert not (tmp_path / "out").exists()


def test_fewshot_split_of_a_valid_file_never_holds_a_boolean_id(cli, tmp_path, good):
    r = cli("fewshot", good / "gt.json", "--out", tmp_path / "s", "--shots", "1", "-q")
    assert r.code == 0, r.err
    for split in (tmp_path / "s").glob("*shot*.json"):
        data = json.loads(split.read_text())
        assert all(type(im["id"]) is int for im in data["images"])


def test_evaluate_warns_when_the_ground_truth_has_no_annotations(cli, tmp_path, good):
    gt = tmp_path / "empty_gt.json"
    gt.write_text(json.dumps({**GT, "annotations": []}))
    r = cli("evaluate", "--gt", gt, "--results", good / "dets.json", "--json")
    assert r.code == 0
    warning = f"warning: {gt}: the ground truth has no annotations, so every AP and AR is undefined ('-')"
    assert warning in r.err.splitlines(), r.err
    assert json.loads(r.out)["summary"]["AP"] in (None, -1, -1.0)
