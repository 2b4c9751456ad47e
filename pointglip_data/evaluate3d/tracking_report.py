"""The report folder of `evaluate3d --task tracking`: metrics_summary.json and metrics_details.json (the devkit's
TrackingEval files and format), report.md, and the per-class MOTAR / MOTP curves over recall (plots/amota.png).

metrics_summary.json is written with Python's json and indent 2 as the devkit writes it (NaN literal where a metric is
undefined), last: a folder holding it holds a finished report.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from pointglip_data.evaluate3d.config import TRACKING_METRICS
from pointglip_data.evaluate3d.report import (
    DETAILS_JSON,
    PLOTS_DIR,
    REPORT_MD,
    SUMMARY_JSON,
    ReportFiles,
    check_report_folder,
    dumps_devkit,
)
from pointglip_data.evaluate3d.tracking import TrackingEvaluation
from pointglip_data.io.atomic import atomic_path, atomic_write_text
from pointglip_data.io.schema import validate

SCHEMA = "tracking_metrics_summary"


def write_tracking_report(
    ev: TrackingEvaluation, out_dir: str | Path, *, plots: bool = True, overwrite: bool = False
) -> ReportFiles:
    """Write the report folder; the summary is validated against its schema before anything is written."""
    out = Path(out_dir)
    check_report_folder(out, overwrite=overwrite)
    summary = ev.summary()
    validate(json.loads(dumps_devkit(summary)), SCHEMA)
    out.mkdir(parents=True, exist_ok=True)
    plot_files = [write_curves(ev, out / PLOTS_DIR / "amota.png")] if plots else []
    atomic_write_text(out / REPORT_MD, render_markdown(ev, [p.relative_to(out).as_posix() for p in plot_files]))
    atomic_write_text(out / DETAILS_JSON, dumps_devkit(ev.details()))
    atomic_write_text(out / SUMMARY_JSON, dumps_devkit(summary))
    return ReportFiles(out / SUMMARY_JSON, out / DETAILS_JSON, out / REPORT_MD, tuple(plot_files))


def tracking_rows(ev: TrackingEvaluation) -> list[list]:
    """One row per class and an 'all' row: the 17 metrics in the devkit's order."""
    rows = [[c, *[ev.label_metrics[m][c] for m in TRACKING_METRICS]] for c in ev.config.class_names]
    rows.append(["all", *[ev.overall(m) for m in TRACKING_METRICS]])
    return rows


def fmt(metric: str, v: float) -> str:
    """The devkit's print precision per metric (`metric_name_to_print_format`)."""
    if v != v:
        return "n/a"
    if metric in ("amota", "amotp", "motar", "recall", "mota", "motp"):
        return f"{v:.3f}"
    if metric in ("tid", "lgd"):
        return f"{v:.2f}"
    if metric == "faf":
        return f"{v:.1f}"
    return f"{int(v)}" if math.isfinite(v) else str(v)


def render_markdown(ev: TrackingEvaluation, plots: list[str]) -> str:
    head = "| class | " + " | ".join(m.upper() for m in TRACKING_METRICS) + " |"
    sep = "|---" * (len(TRACKING_METRICS) + 1) + "|"
    body = [
        "| " + r[0] + " | " + " | ".join(fmt(m, v) for m, v in zip(TRACKING_METRICS, r[1:])) + " |"
        for r in tracking_rows(ev)
    ]
    lines = [
        "# nuScenes tracking evaluation",
        "",
        f"Split `{ev.split}`: {ev.num_samples:,} samples in {ev.num_scenes:,} scenes; "
        f"{ev.pred_counts.after_bike_racks:,} predicted and {ev.gt_counts.after_bike_racks:,} ground-truth boxes "
        "after filtering (before interpolation). Settings: the devkit's tracking_nips_2019 "
        f"({ev.config.num_thresholds} recall thresholds from {ev.config.min_recall}, match within "
        f"{ev.config.dist_th_tp} m).",
        "",
        f"**AMOTA {fmt('amota', ev.overall('amota'))}**, AMOTP {fmt('amotp', ev.overall('amotp'))} m; "
        "the other metrics are taken at each class's best-MOTA threshold (counts summed over classes).",
        "",
        head,
        sep,
        *body,
        "",
    ]
    lines += [f"![{p}]({p})" for p in plots]
    return "\n".join(lines) + "\n"


def write_curves(ev: TrackingEvaluation, path: Path) -> Path:
    """MOTAR and MOTP over the hypothetical recall, one line per class (what AMOTA / AMOTP average)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for c, md in ev.metric_data.items():
        if (md["recall_hypo"] == md["recall_hypo"]).any():
            axes[0].plot(md["recall_hypo"], md["motar"], label=c)
            axes[1].plot(md["recall_hypo"], md["motp"], label=c)
    for ax, name in zip(axes, ("MOTAR", "MOTP (m)")):
        ax.set_xlabel("recall")
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=100)
    plt.close(fig)
    return path
