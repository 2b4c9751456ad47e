"""CI outputs: a Markdown summary fit for a job page (`--summary-md`, also appended to `$GITHUB_STEP_SUMMARY` when
that is set) and JUnit XML with one test case per gate (`--junit`), which CI systems list as tests.

Both files are written atomically (temporary name, then rename); the step summary is appended to, as GitHub asks.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

from pointglip_data.errors import OutputError
from pointglip_data.evaluate.gates import OPTION_OF_KIND, GateResult
from pointglip_data.evaluate.report import EvalReport
from pointglip_data.io.atomic import atomic_write_text

STEP_SUMMARY_ENV = "GITHUB_STEP_SUMMARY"


@dataclass(frozen=True)
class CiFiles:
    """What `write_ci_outputs` wrote: the summary file, the JUnit file, and the step summary appended to (or None)."""

    summary_md: Path | None
    junit: Path | None
    step_summary: Path | None


def gates_markdown(results: tuple[GateResult, ...]) -> list[str]:
    """The gate table of a summary (no lines when there are no gates)."""
    if not results:
        return []
    failed = sum(not r.passed for r in results)
    verdict = "**all gates passed**" if not failed else f"**{failed} of {len(results)} gates failed**"
    lines = ["", f"### Gates: {verdict}", "", "| gate | option | result | detail |", "|---|---|---|---|"]
    for r in results:
        mark = "pass" if r.passed else "**FAIL**"
        lines.append(f"| `{r.gate.name}` | `{OPTION_OF_KIND[r.gate.kind]}` | {mark} | {r.message} |")
    return lines


def evaluate_markdown(report: EvalReport, *, top_classes: int = 10) -> str:
    """The job-page summary of one evaluation: inputs, the headline metrics, the gates, the weakest classes."""
    sm, c = report.summary, report.counts
    lines = [
        "## pointglip evaluate",
        "",
        f"`{report.results}` on `{report.ground_truth}`: {report.num_images:,} images, "
        f"{report.num_ground_truth:,} ground-truth boxes, {report.num_detections:,} detections",
        "",
        "| AP | AP50 | AP75 | AP_small | AP_medium | AP_large | AR100 |",
        "|---:|---:|---:|---:|---:|---:|---:|",
        "| "
        + " | ".join(_num(sm[k]) for k in ("AP", "AP50", "AP75", "AP_small", "AP_medium", "AP_large", "AR100"))
        + " |",
        "",
        f"TP {c.tp:,}, FP {c.fp:,}, FN {c.fn:,} at IoU >= {report.settings.count_iou:g} and score >= "
        f"{report.settings.score_threshold:g}.",
    ]
    lines += gates_markdown(report.gates)
    scored = sorted((k for k in report.categories if k.ap >= 0), key=lambda k: (k.ap, k.name))
    if scored:
        shown = scored[:top_classes]
        lines += [
            "",
            f"### Weakest classes ({len(shown)} of {len(scored)} by AP)",
            "",
            "| class | GT | dets | AP | AP50 |",
            "|---|---:|---:|---:|---:|",
        ]
        lines += [
            f"| {k.name} | {k.num_ground_truth:,} | {k.num_detections:,} | {_num(k.ap)} | {_num(k.ap50)} |"
            for k in shown
        ]
    return "\n".join(lines) + "\n"


def _num(v: float | None) -> str:
    return "-" if v is None or v < 0 else f"{v:.4f}"


def junit_xml(suite: str, results: tuple[GateResult, ...], *, seconds: float = 0.0) -> str:
    """JUnit XML: one <testsuite> named `suite` with one <testcase> per gate, a <failure> on each failed one.

    A run without gates gives one passing test case `evaluated` so the file is never an empty suite (some CI
    readers reject those)."""
    failures = sum(not r.passed for r in results)
    root = ET.Element("testsuites", name="pointglip", tests=str(max(len(results), 1)), failures=str(failures))
    ts = ET.SubElement(
        root,
        "testsuite",
        name=suite,
        tests=str(max(len(results), 1)),
        failures=str(failures),
        errors="0",
        skipped="0",
        time=f"{seconds:.3f}",
    )
    if not results:
        ET.SubElement(ts, "testcase", classname=suite, name="evaluated", time=f"{seconds:.3f}")
    for r in results:
        case = ET.SubElement(ts, "testcase", classname=f"{suite}.{r.gate.kind}", name=r.gate.name, time="0")
        if not r.passed:
            failure = ET.SubElement(case, "failure", message=r.message, type=OPTION_OF_KIND[r.gate.kind])
            failure.text = r.message
        else:
            out = ET.SubElement(case, "system-out")
            out.text = r.message
    ET.indent(root)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def check_ci_paths(*paths: Path | None) -> None:
    """Raise OutputError for an output path that is a folder or whose folder cannot hold it (before any work)."""
    for p in paths:
        if p is None:
            continue
        if p.is_dir():
            raise OutputError(f"{p}: is a folder, expected a file name")
        if p.parent.exists() and not p.parent.is_dir():
            raise OutputError(f"{p.parent}: exists and is not a folder")


def write_ci_outputs(
    markdown: str,
    junit: str,
    *,
    summary_md: Path | None,
    junit_path: Path | None,
    environ: dict[str, str] | None = None,
) -> CiFiles:
    """Write the summary and the JUnit file where asked, and append the summary to $GITHUB_STEP_SUMMARY if set."""
    env = os.environ if environ is None else environ
    if summary_md is not None:
        atomic_write_text(summary_md, markdown)
    if junit_path is not None:
        atomic_write_text(junit_path, junit)
    step = env.get(STEP_SUMMARY_ENV)
    step_path = Path(step) if step else None
    if step_path is not None:
        try:
            with open(step_path, "a", encoding="utf-8") as f:
                f.write(markdown if markdown.endswith("\n") else markdown + "\n")
        except OSError as exc:
            raise OutputError(f"{step_path} (${STEP_SUMMARY_ENV}): cannot append ({exc.strerror})") from None
    return CiFiles(summary_md=summary_md, junit=junit_path, step_summary=step_path)
