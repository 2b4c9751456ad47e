"""`pointglip compare BASE NEW`: deltas per metric and class, --max-drop gates (exit 10), the verdict, the JSON and
CI outputs, and the refusals: different ground truth, malformed or foreign report.json (one line, exit 2, nothing
written)."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from helpers import assert_one_line_error

from pointglip_data.evaluate import evaluate
from pointglip_data.evaluate.synthetic import SyntheticSpec, make_case
from pointglip_data.io.schema import validate


@pytest.fixture(scope="module")
def reports(tmp_path_factory):
    """Two reports on one ground truth (the second with reshuffled scores) and one on another ground truth."""
    from pointglip_data.cli.main import main

    folder = tmp_path_factory.mktemp("compare")
    rng = np.random.default_rng(4)
    gt, results = make_case(SyntheticSpec(num_images=15, num_categories=3, gt_per_image=5, dets_per_image=25), rng)
    worse = [dict(r, score=round(r["score"] * float(rng.random()), 3)) for r in results]
    (folder / "gt.json").write_text(json.dumps(gt))
    (folder / "base.json").write_text(json.dumps(results))
    (folder / "new.json").write_text(json.dumps(worse))
    gt2 = dict(gt, annotations=gt["annotations"][:-1])
    (folder / "gt2.json").write_text(json.dumps(gt2))
    for name, g, r in (("base", "gt", "base"), ("new", "gt", "new"), ("other", "gt2", "base")):
        code = main(["evaluate", "--gt", str(folder / f"{g}.json"), "--results", str(folder / f"{r}.json"),
                     "--out", str(folder / name), "--no-plots", "--quiet"])  # fmt: skip
        assert code == 0
    return folder


def test_compare_deltas_gates_and_outputs(cli, reports, tmp_path):
    base = json.loads((reports / "base" / "report.json").read_text())
    new = json.loads((reports / "new" / "report.json").read_text())
    drop = base["summary"]["AP"] - new["summary"]["AP"]
    assert drop > 0
    res = cli("compare", reports / "base", reports / "new" / "report.json", "--max-drop",
              f"AP={drop / 2:.6f},AP50=1", "--out", tmp_path / "cmp.json", "--summary-md", tmp_path / "s.md",
              "--junit", tmp_path / "j.xml")  # fmt: skip
    assert_one_line_error(res, 10, "1 of 2 gates failed (--max-drop): AP ")
    assert "verdict: fail" in res.out
    data = json.loads((tmp_path / "cmp.json").read_text())
    validate(data, "compare")
    assert data["verdict"] == "fail" and data["same_ground_truth"]
    for m in data["metrics"]:
        b, n = base["summary"][m["metric"]], new["summary"][m["metric"]]
        assert m["base"] == b and m["new"] == n and m["delta"] == pytest.approx(n - b, abs=1e-15)
    for c, cb, cn in zip(data["classes"], base["categories"], new["categories"]):
        assert c["name"] == cb["name"] and c["AP"]["delta"] == pytest.approx(cn["AP"] - cb["AP"], abs=1e-15)
    assert [g["passed"] for g in data["gates"]] == [False, True]
    assert "**fail**" in (tmp_path / "s.md").read_text()
    cases = ET.parse(tmp_path / "j.xml").getroot().findall(".//testcase")
    assert [c.find("failure") is not None for c in cases] == [True, False]

    ok = cli("compare", reports / "base", reports / "new", "--max-drop", f"AP={drop + 1e-9:.9f}", "--json")
    assert ok.code == 0, ok.err
    assert json.loads(ok.out)["verdict"] == "worse"
    same = cli("compare", reports / "base", reports / "base", "--json")
    assert same.code == 0 and json.loads(same.out)["verdict"] == "same"
    assert all(m["delta"] in (0.0, None) for m in json.loads(same.out)["metrics"])


def test_compare_refuses_different_ground_truth(cli, reports, tmp_path):
    res = cli("compare", reports / "base", reports / "other", "--out", tmp_path / "cmp.json")
    assert_one_line_error(res, 2, "their ground truth differs (SHA-256")
    assert "--allow-different-gt" in res.err and not (tmp_path / "cmp.json").exists()
    ok = cli("compare", reports / "base", reports / "other", "--allow-different-gt", "--json")
    assert ok.code == 0 and "warning: compared although their ground truth differs" in ok.err
    assert json.loads(ok.out)["same_ground_truth"] is False


def test_compare_refuses_a_report_of_unknown_ground_truth(cli, reports, tmp_path):
    from pointglip_data.evaluate import write_report

    gt = json.loads((reports / "gt.json").read_text())
    dets = json.loads((reports / "base.json").read_text())
    write_report(evaluate(gt, dets), tmp_path / "mem", plots=False)  # from memory: no SHA-256
    res = cli("compare", reports / "base", tmp_path / "mem")
    assert_one_line_error(res, 2, "is unknown (evaluated from memory, no SHA-256)")


@pytest.mark.parametrize(
    "content, match",
    [
        (b"{not json", "malformed JSON"),
        (b"[1, 2]", "not a pointglip evaluate report (format 'list'"),
        (b'{"images": [], "annotations": []}', "not a pointglip evaluate report (format None"),
        ("summary", "report at (top level): 'summary' is a required property"),
        ("AP", "not a valid pointglip evaluate report at summary/AP"),
    ],
)
def test_compare_bad_report_files(cli, reports, tmp_path, content, match):
    bad = tmp_path / "bad.json"
    if isinstance(content, bytes):
        bad.write_bytes(content)
    else:
        data = json.loads((reports / "base" / "report.json").read_text())
        if content == "summary":
            del data["summary"]
        else:
            data["summary"]["AP"] = "high"
        bad.write_text(json.dumps(data))
    res = cli("compare", reports / "base", bad, "--out", tmp_path / "cmp.json", "--summary-md", tmp_path / "s.md")
    assert_one_line_error(res, 2, match)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.json"]


def test_compare_missing_file_and_bad_gate(cli, reports, tmp_path):
    assert_one_line_error(cli("compare", reports / "base", tmp_path / "none.json"), 2, "report.json not found")
    res = cli("compare", reports / "base", reports / "new", "--max-drop", "mAP=0.1")
    assert_one_line_error(res, 2, "--max-drop: unknown metric 'mAP'")
