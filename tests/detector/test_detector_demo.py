"""`pointglip demo --tiny`: synth -> convert -> fewshot -> train -> detect -> evaluate -> report, as CI runs it."""

from __future__ import annotations

import json

import pytest

pytest.importorskip("torch")

from pointglip_data.io.schema import validate


def test_tiny_demo_runs_every_stage_and_prints_the_table(cli, tmp_path, ci_report):
    out = tmp_path / "demo"
    res = cli("demo", "--tiny", "--out", out)
    assert res.code == 0, res.err
    ci_report("pointglip demo --tiny: evaluation (the report files stay in the output folder)", res.out)
    for stage in ("synth", "convert", "fewshot", "train", "detect", "evaluate", "lift", "evaluate3d", "track"):
        assert f"demo: {stage}" in res.err
    for model in ("detector", "depth-blob", "random-boxes"):
        assert model in res.out
    assert "detector per class" in res.out and "report:" in res.out
    assert "2 epochs check the chain" in res.out
    summary = json.loads((out / "demo.json").read_text())
    assert set(summary["scores"]) == {"detector", "depth-blob", "random-boxes"}
    assert summary["epochs_run"] == 2 and (out / "run" / "best.pt").is_file()
    validate(json.loads((out / "dets.json").read_text()), "detections")
    report = json.loads((out / "report" / "report.json").read_text())
    validate(report, "report")
    assert report["summary"]["AP"] == summary["scores"]["detector"]["AP"]
    assert (out / "report" / "report.md").is_file()
    # The 3D half: the detector's val boxes lifted to a nuScenes results file, scored by evaluate3d.
    from pointglip_data.evaluate3d import load_results

    assert "demo 3D" in res.out and "NDS" in res.out and "report3d:" in res.out
    boxes = load_results(out / "boxes3d.json")
    assert len(boxes) == summary["scores3d"]["boxes"]
    metrics = json.loads((out / "report3d" / "metrics_summary.json").read_text())
    assert metrics["nd_score"] == summary["scores3d"]["NDS"] and metrics["mean_ap"] == summary["scores3d"]["mAP"]
    assert (out / "report3d" / "report.md").is_file()
    # Splits came from fewshot, boxes from convert, images on disk from convert too.
    assert (out / "splits" / "instances_10shot_seed0.json").is_file()
    assert (out / "converted" / "coco_val.json").is_file()
    again = cli("demo", "--tiny", "--out", out)
    assert again.code == 5 and "pass --overwrite" in again.err
    # Tracking: the lifted boxes tracked and scored with the nuScenes tracking metric.
    assert "demo tracking" in res.out and "AMOTA" in res.out and "report_tracking:" in res.out
    tracking = json.loads((out / "report_tracking" / "metrics_summary.json").read_text())
    validate(tracking, "tracking_metrics_summary")
    assert summary["tracking"]["tracks"] > 0 and (out / "tracks.json").is_file()
