"""Numbers that do not mislead: detect's sidecar record, the partial-coverage warning, --prompted-only, the
F1-maximising operating point, and the report's provenance section."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pointglip_data.evaluate import evaluate
from pointglip_data.evaluate.operating import best_f1_point
from pointglip_data.evaluate.provenance import read_provenance, sidecar_path, write_provenance
from pointglip_data.evaluate.synthetic import SyntheticSpec, make_case
from pointglip_data.io.schema import validate


def _case(tmp_path: Path, keep: tuple[int, ...] = (1, 2)) -> tuple[Path, Path, dict]:
    """Four categories of ground truth; results only for the category ids in `keep` (as a 2-class prompt gives)."""
    gt, results = make_case(SyntheticSpec(num_images=12, num_categories=4, gt_per_image=6, dets_per_image=20, crowd=0.0),
                            np.random.default_rng(3))  # fmt: skip
    results = [r for r in results if r["category_id"] in keep]
    gt_path, res_path = tmp_path / "gt.json", tmp_path / "dets.json"
    gt_path.write_text(json.dumps(gt))
    res_path.write_text(json.dumps(results))
    return gt_path, res_path, gt


def _record(res_path: Path, gt: dict, keep: tuple[int, ...]) -> Path:
    names = {c["id"]: c["name"] for c in gt["categories"]}
    return write_provenance(
        res_path,
        backend="builtin",
        checkpoint="run/best.pt",
        prompt=". ".join(names[k] for k in keep),
        classes=[(names[k], k) for k in keep],
        num_detections=len(json.loads(res_path.read_text())),
        images="gt.json",
        num_images=len(gt["images"]),
        settings={"score_thr": 0.05},
    )


def test_best_f1_point_is_the_best_of_every_threshold() -> None:
    rng = np.random.default_rng(0)
    for _ in range(50):
        d = int(rng.integers(1, 40))
        scores = np.round(rng.random(d), 1)  # many ties
        state = rng.integers(0, 3, d)  # 0 ignored, 1 TP, 2 FP
        is_tp, is_fp = state == 1, state == 2
        num_gt = int(is_tp.sum() + rng.integers(0, 5))
        point = best_f1_point(scores, is_tp, is_fp, num_gt)
        best = 0.0
        for t in np.unique(scores):
            keep = scores >= t
            tp, fp = int((is_tp & keep).sum()), int((is_fp & keep).sum())
            best = max(best, 2 * tp / (2 * tp + fp + num_gt - tp) if num_gt + fp else 0.0)
        if point.score_threshold is None:
            assert best == 0.0 and point.counts.tp == 0 and point.counts.fn == num_gt
        else:
            assert point.counts.f1 == pytest.approx(best)
            keep = scores >= point.score_threshold
            assert point.counts.tp == int((is_tp & keep).sum()) and point.counts.fp == int((is_fp & keep).sum())


def test_the_sidecar_names_its_results_file_and_goes_stale_with_it(tmp_path) -> None:
    gt_path, res_path, gt = _case(tmp_path)
    path = _record(res_path, gt, (1, 2))
    assert path == sidecar_path(res_path) == tmp_path / "dets.json.meta.json"
    data = json.loads(path.read_text())
    validate(data, "detections_meta")
    assert [c["category_id"] for c in data["classes"]] == [1, 2] and data["results"] == "dets.json"
    assert read_provenance(res_path) == (data, None)
    res_path.write_text("[]")  # replaced by other means: the record no longer describes it
    record, why = read_provenance(res_path)
    assert record is None and "describes other results" in why


def test_evaluate_warns_on_partial_coverage_and_prompted_only_restricts(cli, tmp_path) -> None:
    gt_path, res_path, gt = _case(tmp_path)
    r = cli("evaluate", "--gt", gt_path, "--results", res_path, "-q")
    assert r.code == 0 and r.out == ""
    assert "detections for only 2 of the 4" in r.err and "--categories" in r.err  # no record: by detections

    _record(res_path, gt, (1, 2))
    r = cli("evaluate", "--gt", gt_path, "--results", res_path, "--json")
    assert r.code == 0
    assert "prompted for 2 of the 4" in r.err and "--prompted-only" in r.err
    full = json.loads(r.out)
    validate(full, "report")
    assert full["provenance"]["detect"]["checkpoint"] == "run/best.pt"
    assert full["provenance"]["ground_truth_sha256"] and full["best_f1"]["f1"] >= full["counts"]["f1"]

    r = cli("evaluate", "--gt", gt_path, "--results", res_path, "--prompted-only", "--out", tmp_path / "rep")
    assert r.code == 0 and "warning" not in r.err, r.err
    assert "results from: builtin backend, checkpoint run/best.pt" in r.out
    report = json.loads((tmp_path / "rep" / "report.json").read_text())
    assert report["settings"]["category_ids"] == [1, 2]
    names = [c["name"] for c in gt["categories"][:2]]
    by_categories = evaluate(gt_path, res_path, categories=names)
    assert report["summary"]["AP"] == by_categories.ap  # the same numbers as naming the classes
    assert report["summary"]["AP"] > full["summary"]["AP"]
    md = (tmp_path / "rep" / "report.md").read_text()
    tail = md[md.index("## Inputs and provenance") :]
    assert "backend `builtin`, checkpoint `run/best.pt`" in tail and "Prompted classes:" in tail
    assert "(maximises F1)" in md


def test_prompted_only_needs_the_record(cli, tmp_path) -> None:
    gt_path, res_path, _ = _case(tmp_path)
    r = cli("evaluate", "--gt", gt_path, "--results", res_path, "--prompted-only")
    assert r.code == 2 and "dets.json.meta.json: not found" in r.err and "--categories" in r.err
    r = cli("evaluate", "--gt", gt_path, "--results", res_path, "--prompted-only", "--categories", "1")
    assert r.code == 2 and "exclude each other" in r.err


def test_a_report_without_a_record_says_its_origin_is_unknown(tmp_path) -> None:
    from pointglip_data.evaluate.report import render_markdown

    gt_path, res_path, _ = _case(tmp_path, keep=(1, 2, 3, 4))
    report = evaluate(gt_path, res_path)
    assert report.coverage_warning() is None and report.detect_record is None
    md = render_markdown(report)
    assert md.rstrip().splitlines()[-1].startswith("- Produced by: unknown")
    with pytest.warns(UserWarning, match="describes other results"):
        _record(res_path, json.loads(gt_path.read_text()), (1,))
        res_path.write_text(res_path.read_text() + " ")
        evaluate(gt_path, res_path)
