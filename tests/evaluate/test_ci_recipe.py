"""docs/evaluate.md's GitHub Actions recipe, run as written: every `run:` step but the install one, in a fresh
folder with $GITHUB_STEP_SUMMARY set; then the same job with a gate above the result, which must fail with exit 10."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
DOC = ROOT / "docs" / "evaluate.md"


def _steps() -> list[dict]:
    block = re.search(r"^```yaml\n(.*?)^```", DOC.read_text(), re.S | re.M)
    assert block, "docs/evaluate.md has no yaml block"
    job = yaml.safe_load(block.group(1))
    return job["jobs"]["evaluate"]["steps"]


def _run(steps: list[dict], folder: Path, step_summary: Path) -> list[int]:
    env = dict(os.environ, GITHUB_STEP_SUMMARY=str(step_summary), PYTHONPATH=str(ROOT))
    prelude = f'pointglip() {{ "{sys.executable}" -m pointglip_data "$@"; }}\n'
    codes = []
    for step in steps:
        if "run" not in step or step["run"].startswith("pip install"):
            continue  # actions, and the install step (the package is installed here)
        res = subprocess.run(["bash", "-e", "-c", prelude + step["run"]], cwd=folder, env=env, capture_output=True,
                             text=True)  # fmt: skip
        codes.append(res.returncode)
        if res.returncode:
            assert "Traceback" not in res.stderr, res.stderr
            break
    return codes


@pytest.mark.slow
def test_the_ci_recipe_runs_and_its_gate_can_fail(tmp_path):
    steps = _steps()
    assert [s.get("name") for s in steps if "run" in s] == [
        "Install", "Make and convert the embedded dataset", "Detect", "Evaluate with a gate",
    ]  # fmt: skip
    ok, summary = tmp_path / "ok", tmp_path / "ok_step.md"
    ok.mkdir()
    assert _run(steps, ok, summary) == [0, 0, 0]
    text = summary.read_text()
    assert "## pointglip evaluate" in text and "**all gates passed**" in text
    assert (ok / "summary.md").read_text() == text
    cases = ET.parse(ok / "gates.xml").getroot().findall(".//testcase")
    assert [c.get("name") for c in cases] == ["AP50 >= 0.03"] and cases[0].find("failure") is None
    assert (ok / "report" / "report.json").is_file()

    strict = [dict(s, run=s["run"].replace("AP50=0.03", "AP50=0.9")) if "run" in s else s for s in steps]
    bad, bad_summary = tmp_path / "bad", tmp_path / "bad_step.md"
    bad.mkdir()
    assert _run(strict, bad, bad_summary) == [0, 0, 10]
    assert "**1 of 1 gates failed**" in bad_summary.read_text()
    assert ET.parse(bad / "gates.xml").getroot().find(".//failure") is not None
