"""`pointglip compare BASE NEW`: two evaluation reports on the same ground truth, with deltas, gates and a verdict."""

from __future__ import annotations

import sys
from pathlib import Path

import typer

from pointglip_data.cli import options
from pointglip_data.cli.console import make_table, print_json, stdout
from pointglip_data.errors import GateFailedError

HELP = """Compare two `pointglip evaluate` reports (report.json, or the folders holding them) made on the same ground
truth: the 12 COCO metrics and every class's AP / AP50 / AP75 / AR100, new minus base, and a verdict
(better / worse / same by AP, or fail when a gate fails).

Reports from different ground truth (their SHA-256 in provenance differ, or one is unknown) are refused unless
--allow-different-gt. --max-drop AP=0.01,AP50=0.02 exits 10 when a metric drops by more than that; --summary-md and
--junit write a CI summary and JUnit XML (one test case per gate), as for `evaluate`.
Example: pointglip compare baseline/report.json report/report.json --max-drop AP=0.01
"""


def register(app: typer.Typer) -> None:
    """Add this stage's commands to `app`."""
    app.command("compare", help=HELP, no_args_is_help=True)(compare_command)


def compare_command(
    base: Path = typer.Argument(..., help="The baseline report.json (or its report folder).", show_default=False),
    new: Path = typer.Argument(..., help="The new report.json (or its report folder).", show_default=False),
    max_drop: str | None = typer.Option(
        None,
        "--max-drop",
        help="Gates: METRIC=VALUE comma list (e.g. AP=0.01); exit 10 if a metric drops by more than its value.",
        show_default=False,
    ),
    allow_different_gt: bool = typer.Option(
        False, "--allow-different-gt", help="Compare reports made from different (or unknown) ground truth."
    ),
    out: Path | None = typer.Option(
        None, "--out", help="Write the comparison as JSON (schemas/compare.schema.json).", show_default=False
    ),
    summary_md: Path | None = options.summary_md(),
    junit: Path | None = options.junit(),
    overwrite: bool = options.overwrite("Replace an existing --out file."),
    json_out: bool = options.json_out("Print the comparison as JSON on stdout (no tables)."),
    quiet: bool = options.quiet("Print nothing but warnings and errors."),
) -> None:
    from pointglip_data.evaluate.ci import check_ci_paths, junit_xml, write_ci_outputs
    from pointglip_data.evaluate.compare import (
        check_comparison_path,
        compare_markdown,
        compare_reports,
        write_comparison,
    )
    from pointglip_data.evaluate.gates import failed_message, parse_gates

    gates = parse_gates(max_drop, "max_drop")
    check_ci_paths(summary_md, junit)
    if out is not None:
        check_comparison_path(out, overwrite=overwrite)
    comparison = compare_reports(
        _report_file(base), _report_file(new), max_drop=gates, allow_different_gt=allow_different_gt
    )
    if out is not None:
        write_comparison(comparison, out, overwrite=overwrite)
    write_ci_outputs(
        compare_markdown(comparison),
        junit_xml("pointglip.compare", comparison.gates),
        summary_md=summary_md,
        junit_path=junit,
    )
    for note in comparison.notes:
        sys.stderr.write(f"warning: {note}\n")
    if json_out:
        print_json(comparison.to_dict())
    elif not quiet:
        _print_tables(comparison)
    failed = failed_message(comparison.gates)
    if failed:
        raise GateFailedError(failed)


def _report_file(path: Path) -> Path:
    """A report folder stands for its report.json."""
    return path / "report.json" if path.is_dir() else path


def _print_tables(c) -> None:
    console = stdout()
    if not console.is_terminal:
        console.width = max(console.width, 120)

    def num(v: float | None) -> str:
        return "-" if v is None else f"{v:.4f}"

    def delta(v: float | None) -> str:
        return "-" if v is None else f"{v:+.4f}"

    console.print(
        make_table(
            f"compare: {c.new} against {c.base}",
            ["metric", "base", "new", "delta"],
            [[m.name, num(m.base), num(m.new), delta(m.delta)] for m in c.metrics],
        )
    )
    rows = []
    for k in c.classes:
        ap, ap50 = k.metric("AP"), k.metric("AP50")
        rows.append([k.name, num(ap.base), num(ap.new), delta(ap.delta), delta(ap50.delta)])
    console.print(make_table("per class", ["class", "base AP", "new AP", "delta AP", "delta AP50"], rows))
    if c.gates:
        console.print(
            make_table(
                "gates (--max-drop)",
                ["gate", "result", "detail"],
                [[r.gate.name, "pass" if r.passed else "FAIL", r.message] for r in c.gates],
            )
        )
    console.print(f"verdict: {c.verdict}")
