"""`pointglip compare BASE NEW`: two evaluation reports (report.json) on the same ground truth, metric by metric and
class by class, with `--max-drop` gates and a verdict.

Both reports must come from the same ground-truth bytes (their `provenance.ground_truth_sha256` equal) unless
`allow_different_gt`: a difference between two ground truths is not a difference between two detectors. A file that
is not a pointglip evaluate report (malformed JSON, another tool's file, a schema violation) is refused by name.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pointglip_data import __version__
from pointglip_data.errors import OutputError, PointglipError, UsageError
from pointglip_data.evaluate.ci import gates_markdown
from pointglip_data.evaluate.gates import Gate, GateResult, check_max_drop
from pointglip_data.evaluate.report import REPORT_FORMAT
from pointglip_data.evaluate.summary import STAT_NAMES
from pointglip_data.io.jsonio import read_json, write_json
from pointglip_data.io.schema import validate

COMPARE_FORMAT = "pointglip-eval-compare"
COMPARE_VERSION = 1
CLASS_METRICS = ("AP", "AP50", "AP75", "AR100")


@dataclass(frozen=True)
class MetricDelta:
    """One metric in both reports (None where undefined, pycocotools' -1) and new - base (None if either is)."""

    name: str
    base: float | None
    new: float | None

    @property
    def delta(self) -> float | None:
        return None if self.base is None or self.new is None else self.new - self.base

    def to_dict(self) -> dict[str, Any]:
        return {"metric": self.name, "base": self.base, "new": self.new, "delta": self.delta}


@dataclass(frozen=True)
class ClassDelta:
    """One class (by name) in either report: its metrics (CLASS_METRICS) in both; absent from one: None there."""

    name: str
    metrics: tuple[MetricDelta, ...]

    def metric(self, name: str) -> MetricDelta:
        return next(m for m in self.metrics if m.name == name)

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, **{m.name: {"base": m.base, "new": m.new, "delta": m.delta} for m in self.metrics}}


@dataclass(frozen=True)
class Comparison:
    """What `compare_reports` returns. verdict: `fail` (a --max-drop gate failed), else `better` / `worse` /
    `same` by the AP difference."""

    base: str
    new: str
    ground_truth_sha256: tuple[str | None, str | None]
    same_ground_truth: bool
    metrics: tuple[MetricDelta, ...]
    classes: tuple[ClassDelta, ...]
    gates: tuple[GateResult, ...]
    notes: tuple[str, ...]

    @property
    def verdict(self) -> str:
        if any(not g.passed for g in self.gates):
            return "fail"
        d = self.metric("AP").delta
        if d is None or d == 0:
            return "same"
        return "better" if d > 0 else "worse"

    def metric(self, name: str) -> MetricDelta:
        return next(m for m in self.metrics if m.name == name)

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": COMPARE_FORMAT,
            "version": COMPARE_VERSION,
            "toolkit_version": __version__,
            "base": self.base,
            "new": self.new,
            "ground_truth_sha256": {"base": self.ground_truth_sha256[0], "new": self.ground_truth_sha256[1]},
            "same_ground_truth": self.same_ground_truth,
            "verdict": self.verdict,
            "metrics": [m.to_dict() for m in self.metrics],
            "classes": [c.to_dict() for c in self.classes],
            "gates": [g.to_dict() for g in self.gates],
            "notes": list(self.notes),
        }


def read_report(path: str | os.PathLike[str]) -> dict[str, Any]:
    """A report.json written by `pointglip evaluate`, or UsageError naming the file and what is wrong with it."""
    p = Path(path)
    data = read_json(p, error=UsageError, what="report.json")
    if not isinstance(data, dict) or data.get("format") != REPORT_FORMAT:
        got = data.get("format") if isinstance(data, dict) else type(data).__name__
        raise UsageError(f"{p}: not a pointglip evaluate report (format {got!r}, expected {REPORT_FORMAT!r})")
    try:
        validate(data, "report")
    except Exception as exc:
        if isinstance(exc, PointglipError):
            raise
        where = "/".join(str(x) for x in getattr(exc, "absolute_path", ())) or "(top level)"
        message = str(getattr(exc, "message", exc)).splitlines()[0][:200]
        raise UsageError(f"{p}: not a valid pointglip evaluate report at {where}: {message}") from None
    return data


def compare_reports(
    base: str | os.PathLike[str],
    new: str | os.PathLike[str],
    *,
    max_drop: tuple[Gate, ...] = (),
    allow_different_gt: bool = False,
) -> Comparison:
    """Compare two report.json files (paths); UsageError for a bad file or different ground truth."""
    b, n = read_report(base), read_report(new)
    sha_b = (b.get("provenance") or {}).get("ground_truth_sha256")
    sha_n = (n.get("provenance") or {}).get("ground_truth_sha256")
    same = sha_b is not None and sha_b == sha_n
    notes: list[str] = []
    if not same:
        why = (
            f"their ground truth differs (SHA-256 {sha_b[:12]}... and {sha_n[:12]}...)"
            if sha_b and sha_n
            else "the ground truth of "
            + (" and ".join(str(p) for p, s in ((base, sha_b), (new, sha_n)) if s is None))
            + " is unknown (evaluated from memory, no SHA-256)"
        )
        if not allow_different_gt:
            raise UsageError(f"{base} vs {new}: {why}; pass --allow-different-gt to compare anyway")
        notes.append(f"compared although {why}")
    if b["settings"] != n["settings"]:
        keys = sorted(k for k in b["settings"] if b["settings"][k] != n["settings"].get(k))
        notes.append(f"the reports were made with different settings ({', '.join(keys)})")
    metrics = tuple(MetricDelta(k, _defined(b["summary"][k]), _defined(n["summary"][k])) for k in STAT_NAMES)
    by_b = {c["name"]: c for c in b["categories"]}
    by_n = {c["name"]: c for c in n["categories"]}
    names = list(by_b) + [k for k in by_n if k not in by_b]
    classes = tuple(
        ClassDelta(
            name,
            tuple(
                MetricDelta(m, _defined(by_b.get(name, {}).get(m)), _defined(by_n.get(name, {}).get(m)))
                for m in CLASS_METRICS
            ),
        )
        for name in names
    )
    only = [k for k in names if (k in by_b) != (k in by_n)]
    if only:
        notes.append(f"classes in one report only: {', '.join(only)}")
    gates = check_max_drop(max_drop, b["summary"], n["summary"])
    return Comparison(
        base=str(base),
        new=str(new),
        ground_truth_sha256=(sha_b, sha_n),
        same_ground_truth=same,
        metrics=metrics,
        classes=classes,
        gates=gates,
        notes=tuple(notes),
    )


def check_comparison_path(out: str | os.PathLike[str], *, overwrite: bool) -> None:
    """OutputError for an --out that is a folder, or an existing file without `overwrite` (before any work)."""
    p = Path(out)
    if p.is_dir():
        raise OutputError(f"{p}: is a folder, expected a file name (e.g. {p / 'compare.json'})")
    if p.exists() and not overwrite:
        raise OutputError(f"{p}: already exists; pass --overwrite to replace it")


def write_comparison(c: Comparison, out: str | os.PathLike[str], *, overwrite: bool = False) -> Path:
    """Write the comparison as JSON (schema `compare`, validated first), atomically."""
    check_comparison_path(out, overwrite=overwrite)
    data = c.to_dict()
    validate(data, "compare")
    write_json(out, data)
    return Path(out)


def compare_markdown(c: Comparison, *, top_classes: int = 10) -> str:
    """The job-page summary of a comparison: verdict, the 12 metrics, the gates, the classes that moved most."""
    lines = [
        "## pointglip compare",
        "",
        f"`{c.new}` against `{c.base}`: **{c.verdict}**"
        + ("" if c.same_ground_truth else " (different or unknown ground truth)"),
        "",
        "| metric | base | new | delta |",
        "|---|---:|---:|---:|",
    ]
    lines += [f"| {m.name} | {_num(m.base)} | {_num(m.new)} | {_delta(m.delta)} |" for m in c.metrics]
    lines += gates_markdown(c.gates)
    moved = sorted(
        (k for k in c.classes if k.metric("AP").delta is not None),
        key=lambda k: (-abs(k.metric("AP").delta or 0), k.name),
    )[:top_classes]
    if moved:
        lines += ["", f"### Classes that moved most (AP, {len(moved)} of {len(c.classes)})", ""]
        lines += ["| class | base AP | new AP | delta | delta AP50 |", "|---|---:|---:|---:|---:|"]
        for k in moved:
            ap, ap50 = k.metric("AP"), k.metric("AP50")
            lines.append(f"| {k.name} | {_num(ap.base)} | {_num(ap.new)} | {_delta(ap.delta)} | {_delta(ap50.delta)} |")
    if c.notes:
        lines += [""] + [f"- Note: {note}." for note in c.notes]
    return "\n".join(lines) + "\n"


def _defined(v: Any) -> float | None:
    return None if v is None or v < 0 else float(v)


def _num(v: float | None) -> str:
    return "-" if v is None else f"{v:.4f}"


def _delta(v: float | None) -> str:
    return "-" if v is None else f"{v:+.4f}"
