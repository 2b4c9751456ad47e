"""`evaluate --slice-by FIELD`: each image slice's 12 statistics equal pycocotools run with params.imgIds = the
slice's images (differential), values as text with '(missing)', and an unknown field refused (exit 2, the line lists
the fields there are, nothing written)."""

from __future__ import annotations

import contextlib
import copy
import io
import json

import numpy as np
import pytest
from helpers import assert_one_line_error
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

from pointglip_data.evaluate import evaluate
from pointglip_data.evaluate.synthetic import SyntheticSpec, make_case
from pointglip_data.io.schema import validate

CAMERAS = ("CAM_FRONT", "CAM_BACK", "CAM_FRONT_LEFT")


def _case(seed):
    rng = np.random.default_rng(seed)
    gt, results = make_case(SyntheticSpec(num_images=30, num_categories=4, gt_per_image=6, dets_per_image=40), rng)
    for img in gt["images"]:
        img["camera"] = CAMERAS[int(rng.integers(0, 3))]
        if rng.random() < 0.8:
            img["scene_token"] = int(rng.integers(0, 3))  # a non-string value: sliced by its text
    return gt, results


def _pycocotools_on(gt, results, image_ids):
    with contextlib.redirect_stdout(io.StringIO()):
        coco = COCO()
        coco.dataset = copy.deepcopy(gt)
        coco.createIndex()
        e = COCOeval(coco, coco.loadRes(copy.deepcopy(results)), "bbox")
        e.params.imgIds = sorted(image_ids)
        e.evaluate()
        e.accumulate()
        e.summarize()
    return e.stats


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_each_slice_equals_pycocotools_on_its_images(seed):
    gt, results = _case(seed)
    report = evaluate(gt, results, slice_by=["camera", "scene_token"])
    assert report.stats == evaluate(gt, results).stats
    seen = set()
    for x in report.slices:
        ids = [img["id"] for img in gt["images"] if str(img.get(x.field, "(missing)")) == x.value]
        assert x.num_images == len(ids) > 0
        assert x.num_ground_truth == sum(a["image_id"] in ids for a in gt["annotations"])
        assert x.num_detections == sum(d["image_id"] in ids for d in results)
        np.testing.assert_allclose(x.stats, _pycocotools_on(gt, results, ids), rtol=0, atol=1e-12)
        seen.add((x.field, x.value))
    assert {v for f, v in seen if f == "camera"} <= set(CAMERAS)
    assert ("scene_token", "(missing)") in seen


def test_cli_slice_by_and_unknown_field(cli, tmp_path):
    gt, results = _case(3)
    (tmp_path / "gt.json").write_text(json.dumps(gt))
    (tmp_path / "d.json").write_text(json.dumps(results))
    ok = cli("evaluate", "--gt", tmp_path / "gt.json", "--results", tmp_path / "d.json", "--slice-by", "camera",
             "--out", tmp_path / "rep", "--no-plots")  # fmt: skip
    assert ok.code == 0, ok.err
    data = json.loads((tmp_path / "rep" / "report.json").read_text())
    validate(data, "report")
    assert sorted(x["value"] for x in data["slices"]) == sorted({img["camera"] for img in gt["images"]})
    assert "## Slices (image fields)" in (tmp_path / "rep" / "report.md").read_text()
    bad = cli("evaluate", "--gt", tmp_path / "gt.json", "--results", tmp_path / "d.json", "--slice-by", "camera,cam",
              "--out", tmp_path / "rep2")  # fmt: skip
    assert_one_line_error(bad, 2, "--slice-by: unknown image field 'cam'; the images have: camera, file_name")
    assert not (tmp_path / "rep2").exists()
