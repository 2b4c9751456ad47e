"""CI gates and reports of `pointglip evaluate`: --fail-under (exit 10 on a failed gate, after writing every output),
--summary-md (and $GITHUB_STEP_SUMMARY), --junit (one test case per gate), and the bad gate inputs (exit 2, nothing
written)."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from helpers import assert_one_line_error

from pointglip_data.errors import GateFailedError, UsageError
from pointglip_data.evaluate import evaluate
from pointglip_data.evaluate.gates import check_fail_under, check_max_drop, parse_gates
from pointglip_data.evaluate.synthetic import SyntheticSpec, make_case
from pointglip_data.io.schema import validate


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("gates")
    gt, results = make_case(SyntheticSpec(num_images=12, num_categories=3, gt_per_image=5, dets_per_image=20),
                            np.random.default_rng(3))  # fmt: skip
    (folder / "gt.json").write_text(json.dumps(gt))
    (folder / "dets.json").write_text(json.dumps(results))
    report = evaluate(folder / "gt.json", folder / "dets.json")
    return folder / "gt.json", folder / "dets.json", report


def test_gate_fail_under_boundaries():
    gates = parse_gates("AP50=0.30, AP=0.2", "fail_under")
    assert [(g.metric, g.bound) for g in gates] == [("AP50", 0.30), ("AP", 0.2)]
    res = check_fail_under(gates, {"AP50": 0.30, "AP": 0.1999})
    assert [r.passed for r in res] == [True, False]  # equal to the bound passes
    undefined = check_fail_under(parse_gates("AP=0", "fail_under"), {"AP": -1.0})
    assert not undefined[0].passed and undefined[0].value is None  # an undefined metric never passes
    drop = check_max_drop(parse_gates("AP=0.01,AP50=0.01", "max_drop"), {"AP": 0.5, "AP50": 0.6},
                          {"AP": 0.49, "AP50": 0.5899})  # fmt: skip
    assert [r.passed for r in drop] == [True, False]


def test_evaluate_gates_pass_and_fail_with_ci_files(cli, files, tmp_path, monkeypatch):
    gt, dets, report = files
    step = tmp_path / "step_summary.md"
    step.write_text("earlier step\n")
    monkeypatch.setenv("GITHUB_STEP_SUMMARY", str(step))
    ap50 = report.summary["AP50"]
    ok = cli("evaluate", "--gt", gt, "--results", dets, "--fail-under", f"AP50={np.floor(ap50 * 1e4) / 1e4:.4f}", "--quiet",
             "--summary-md", tmp_path / "ok.md", "--junit", tmp_path / "ok.xml")  # fmt: skip
    assert ok.code == 0, ok.err
    suite = ET.parse(tmp_path / "ok.xml").getroot()
    assert suite.get("tests") == "1" and suite.get("failures") == "0"

    bad = cli("evaluate", "--gt", gt, "--results", dets, "--out", tmp_path / "rep", "--no-plots", "--quiet",
              "--fail-under", f"AP50=0.01,AP={min(report.ap + 0.05, 1):.4f}",
              "--summary-md", tmp_path / "s.md", "--junit", tmp_path / "j.xml")  # fmt: skip
    line = assert_one_line_error(bad, GateFailedError.exit_code, "1 of 2 gates failed (--fail-under): AP ")
    assert GateFailedError.exit_code == 10 and "<" in line
    # Every output is written before the failing exit: the report (with its gates), the summary and the JUnit file.
    data = json.loads((tmp_path / "rep" / "report.json").read_text())
    validate(data, "report")
    assert [g["passed"] for g in data["gates"]] == [True, False]
    md = (tmp_path / "s.md").read_text()
    assert "**1 of 2 gates failed**" in md and f"| {report.summary['AP']:.4f} |" in md
    cases = ET.parse(tmp_path / "j.xml").getroot().findall(".//testcase")
    assert [c.get("name") for c in cases] == ["AP50 >= 0.01", f"AP >= {min(report.ap + 0.05, 1):.4f}".rstrip("0")]
    assert cases[0].find("failure") is None and cases[1].find("failure") is not None
    # $GITHUB_STEP_SUMMARY is appended to (both runs), never replaced.
    text = step.read_text()
    assert text.startswith("earlier step\n") and text.count("## pointglip evaluate") == 2


@pytest.mark.parametrize(
    "gate, match",
    [
        ("AP5=0.3", "--fail-under: unknown metric 'AP5' (metrics: AP, AP50"),
        ("AP=1.3", "'AP=1.3': 1.3 is outside [0, 1]"),
        ("AP=-0.1", "is outside [0, 1]"),
        ("AP=nan", "is outside [0, 1]"),
        ("AP=high", "'high' is not a number"),
        ("AP", "'AP' is not METRIC=VALUE"),
        ("AP=0.1,AP=0.2", "'AP' is named twice"),
        (",", "no gate given"),
    ],
)
def test_bad_gates_exit_2_and_write_nothing(cli, files, tmp_path, monkeypatch, gate, match):
    gt, dets, _ = files
    step = tmp_path / "step.md"
    monkeypatch.setenv("GITHUB_STEP_SUMMARY", str(step))
    res = cli("evaluate", "--gt", gt, "--results", dets, "--out", tmp_path / "rep", "--fail-under", gate,
              "--summary-md", tmp_path / "s.md", "--junit", tmp_path / "j.xml")  # fmt: skip
    assert_one_line_error(res, UsageError.exit_code, match)
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_summary_path_that_is_a_folder_fails_before_work(cli, files, tmp_path):
    gt, dets, _ = files
    res = cli("evaluate", "--gt", gt, "--results", dets, "--summary-md", tmp_path)
    assert_one_line_error(res, 5, "is a folder, expected a file name")
