"""`detect` writes what produced its results beside them (dets.json.meta.json), and `evaluate` reads it back."""

from __future__ import annotations

import json

from pycocotools.coco import COCO

from pointglip_data.evaluate.provenance import read_provenance
from pointglip_data.io.schema import validate


def test_detect_records_its_prompt_and_backend_and_evaluate_uses_them(cli, toy_data, tmp_path):
    out = tmp_path / "dets.json"
    r = cli("detect", "--backend", "depth-blob", "--images", toy_data.val, "--prompt", "car", "--out", out, "-q")
    assert r.code == 0, r.err
    COCO(str(toy_data.val)).loadRes(str(out))  # the results file stays a plain pycocotools results list
    record, why = read_provenance(out)
    assert why is None and record is not None
    validate(record, "detections_meta")
    assert (record["backend"], record["prompt"], record["checkpoint"]) == ("depth-blob", "car", None)
    assert [c["name"] for c in record["classes"]] == ["car"]
    assert record["num_detections"] == len(json.loads(out.read_text()))

    r = cli("evaluate", "--gt", toy_data.val, "--results", out, "--json")
    assert r.code == 0 and "prompted for 1 of the" in r.err and "--prompted-only" in r.err
    r = cli("evaluate", "--gt", toy_data.val, "--results", out, "--prompted-only", "--json")
    assert r.code == 0 and "warning" not in r.err, r.err
    report = json.loads(r.out)
    assert [c["name"] for c in report["categories"]] == ["car"]
    assert report["provenance"]["detect"]["backend"] == "depth-blob"
