"""Write a report folder: plots/*.png, report.md and report.json (validated against schemas/report.schema.json).

Each file is written to a temporary name and renamed; report.json goes last, so a folder holding report.json holds
a finished report, and an interrupted run leaves the previous report (or none) rather than half of one.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from pointglip_data.errors import OutputError
from pointglip_data.evaluate.report import EvalReport, render_markdown
from pointglip_data.io.atomic import atomic_write_text
from pointglip_data.io.jsonio import write_json
from pointglip_data.io.schema import validate

REPORT_JSON = "report.json"
REPORT_MD = "report.md"
PLOTS_DIR = "plots"
SCHEMA = "report"


@dataclass(frozen=True)
class ReportFiles:
    """Paths written by `write_report` (plots empty when plots were not requested)."""

    json: Path
    markdown: Path
    plots: tuple[Path, ...]


def write_report(
    report: EvalReport, out_dir: str | Path, *, plots: bool = True, overwrite: bool = False
) -> ReportFiles:
    """Write report.json, report.md and (if `plots`) plots/pr_curves.png and plots/ap_per_class.png into `out_dir`.

    An `out_dir` that already holds a report.json raises OutputError unless `overwrite`.
    """
    out = Path(out_dir)
    check_report_folder(out, overwrite=overwrite)
    data = report.to_dict()
    validate(data, SCHEMA)  # a report that breaks its own schema is a bug: fail before writing anything
    plot_files: dict[str, str] = {}
    if plots:
        from pointglip_data.evaluate.plots import write_plots

        plot_files = {title: f"{PLOTS_DIR}/{name}" for title, name in write_plots(report, out / PLOTS_DIR).items()}
    atomic_write_text(out / REPORT_MD, render_markdown(report, plot_files))
    write_json(out / REPORT_JSON, data)
    return ReportFiles(
        json=out / REPORT_JSON, markdown=out / REPORT_MD, plots=tuple(out / p for p in plot_files.values())
    )


def check_report_folder(out_dir: str | Path, *, overwrite: bool) -> None:
    """Raise OutputError if `out_dir` is a file, or already holds a report and `overwrite` is False."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise OutputError(f"{out}: exists and is not a folder")
    if (out / REPORT_JSON).exists() and not overwrite:
        raise OutputError(f"{out}: already holds a report ({REPORT_JSON}); pass --overwrite to replace it")
