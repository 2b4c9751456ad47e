"""The evaluate3d report folder: metrics_summary.json and metrics_details.json (the devkit's files, byte-compatible
format), report.md, and PNG plots (precision-recall per class at each distance threshold, TP errors per class).

metrics_summary.json is written with Python's json and indent 2, as the devkit writes it (so undefined TP errors are
the literal NaN its readers expect), and goes last: a folder holding it holds a finished report.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

from pointglip_data.errors import OutputError
from pointglip_data.evaluate3d.config import TP_METRIC_SHORT, TP_METRICS
from pointglip_data.evaluate3d.evaluator import Evaluation3D
from pointglip_data.io.atomic import TMP_PREFIX, atomic_path, atomic_write_text, remove_stale_temporaries
from pointglip_data.io.schema import validate

SUMMARY_JSON = "metrics_summary.json"
DETAILS_JSON = "metrics_details.json"
REPORT_MD = "report.md"
PLOTS_DIR = "plots"
SCHEMA = "metrics_summary"
OLD_PREFIX = ".old-"  # a report moved aside while its replacement is renamed in


@dataclass(frozen=True)
class ReportFiles:
    summary: Path
    details: Path
    markdown: Path
    plots: tuple[Path, ...]


REPORT_ENTRIES = (SUMMARY_JSON, DETAILS_JSON, REPORT_MD, PLOTS_DIR)


def check_report_folder(out_dir: str | Path, *, overwrite: bool) -> None:
    """Raise OutputError unless `out_dir` can take a report: a new or empty folder, or one holding only a report's
    files and `overwrite`. A folder holding anything else is refused even with `overwrite` (the report replaces the
    folder as a whole, which would delete it); a killed run's temporaries do not count."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise OutputError(f"{out}: exists and is not a folder")
    if not out.is_dir():
        return
    entries = sorted(p.name for p in out.iterdir() if not p.name.startswith(TMP_PREFIX))
    foreign = [name for name in entries if name not in REPORT_ENTRIES]
    if foreign:
        raise OutputError(
            f"{out}: holds files that are not an evaluate3d report ({', '.join(foreign[:3])}"
            f"{', ...' if len(foreign) > 3 else ''}); --out must be a new or empty folder, or a report to --overwrite"
        )
    if entries and not overwrite:
        raise OutputError(f"{out}: already holds a report ({', '.join(entries)}); pass --overwrite to replace it")


def dumps_devkit(obj: dict) -> str:
    """JSON text as the devkit's `json.dump(obj, f, indent=2)` writes it."""
    return json.dumps(obj, indent=2)


def write_report(ev: Evaluation3D, out_dir: str | Path, *, plots: bool = True, overwrite: bool = False) -> ReportFiles:
    """Write the report folder as a whole: every file goes into a temporary folder beside `out_dir`, which is then
    renamed onto it, so an interrupted run leaves the old report (or none), never part of one; a rerun removes what
    a killed one left. The summary is validated against its schema before anything is written."""
    out = Path(out_dir)
    check_report_folder(out, overwrite=overwrite)
    summary = ev.summary()
    validate(json.loads(dumps_devkit(summary)), SCHEMA)
    _remove_leftovers(out)
    try:
        tmp = Path(tempfile.mkdtemp(prefix=f"{TMP_PREFIX}{out.name}.", dir=_made_parent(out)))
    except OSError as exc:
        raise OutputError(f"{out.parent}: cannot write output here ({exc.strerror or exc})") from exc
    try:
        plot_files: list[Path] = []
        if plots:
            plot_files = write_plots(ev, tmp / PLOTS_DIR)
        markdown = render_markdown(ev, [p.relative_to(tmp).as_posix() for p in plot_files])
        atomic_write_text(tmp / REPORT_MD, markdown, fsync=False)
        atomic_write_text(tmp / DETAILS_JSON, dumps_devkit(ev.details()), fsync=False)
        atomic_write_text(tmp / SUMMARY_JSON, dumps_devkit(summary), fsync=False)
        _swap_in(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    files = tuple(out / p.relative_to(tmp) for p in plot_files)
    return ReportFiles(out / SUMMARY_JSON, out / DETAILS_JSON, out / REPORT_MD, files)


def _made_parent(out: Path) -> Path:
    parent = out.parent if str(out.parent) else Path(".")
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{parent}: cannot create the report's folder ({exc.strerror or exc})") from exc
    return parent


def _remove_leftovers(out: Path) -> None:
    """What a killed run left: its temporary report folders beside `out`, a report it had moved aside, and the
    temporaries an older version wrote inside `out`."""
    parent = out.parent if str(out.parent) else Path(".")
    if parent.is_dir():
        for p in [*parent.glob(f"{TMP_PREFIX}{out.name}.*"), *parent.glob(f"{OLD_PREFIX}{out.name}.*")]:
            shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)
    if out.is_dir():
        remove_stale_temporaries(out)


def _swap_in(tmp: Path, out: Path) -> None:
    """Rename the finished folder `tmp` onto `out` (an empty folder, or a report being overwritten)."""
    try:
        if out.is_dir():
            old = out.with_name(f"{OLD_PREFIX}{out.name}.{os.getpid()}")
            os.replace(out, old)
            os.replace(tmp, out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, out)
    except OSError as exc:
        raise OutputError(f"{out}: cannot put the report in place ({exc.strerror or exc})") from exc


def summary_rows(ev: Evaluation3D) -> list[list]:
    """Per class: name, GT boxes, predictions (after filtering), AP (mean over thresholds), the five TP errors."""
    m = ev.metrics
    rows = []
    for name in m.cfg.class_names:
        tp = m.label_tp_errors[name]
        rows.append(
            [name, ev.gt_per_class[name], ev.pred_per_class[name], m.mean_dist_aps[name], *[tp[k] for k in TP_METRICS]]
        )
    return rows


def _num(v: float) -> str:
    return "n/a" if isinstance(v, float) and math.isnan(v) else f"{v:.4f}"


def render_markdown(ev: Evaluation3D, plots: list[str]) -> str:
    m = ev.metrics
    cols = ["class", "GT", "predictions", "AP", *[TP_METRIC_SHORT[k] for k in TP_METRICS]]
    lines = [
        f"# nuScenes detection evaluation: split `{ev.split}`",
        "",
        f"{ev.num_samples:,} samples; {ev.gt_counts.after_bike_racks:,} ground-truth boxes and "
        f"{ev.pred_counts.after_bike_racks:,} predictions after filtering (of {ev.gt_counts.total:,} and "
        f"{ev.pred_counts.total:,}). Metric: the nuScenes detection metric, detection_cvpr_2019 settings "
        "(identical to nuscenes-devkit's DetectionEval).",
        "",
        "| metric | value |",
        "|---|---|",
        f"| mAP | {_num(m.mean_ap)} |",
        *[f"| m{TP_METRIC_SHORT[k]} | {_num(v)} |" for k, v in m.tp_errors.items()],
        f"| NDS | {_num(m.nd_score)} |",
        "",
        "| " + " | ".join(cols) + " |",
        "|" + "---|" * len(cols),
    ]
    for row in summary_rows(ev):
        lines.append("| " + " | ".join([row[0], f"{row[1]:,}", f"{row[2]:,}", *map(_num, row[3:])]) + " |")
    lines += ["", "AP per distance threshold (m):", ""]
    ths = m.cfg.dist_ths
    lines += ["| class | " + " | ".join(f"AP@{t}" for t in ths) + " |", "|---|" + "---|" * len(ths)]
    for name in m.cfg.class_names:
        lines.append(f"| {name} | " + " | ".join(_num(m.label_aps[name][t]) for t in ths) + " |")
    counts = [
        ("ground truth", ev.gt_counts),
        ("predictions", ev.pred_counts),
    ]
    lines += ["", "| boxes | total | within class range | with points | outside bike racks |", "|---|---|---|---|---|"]
    for label, c in counts:
        lines.append(f"| {label} | {c.total:,} | {c.after_distance:,} | {c.after_points:,} | {c.after_bike_racks:,} |")
    if ev.open_vocabulary:
        extra = ", ".join(f"{k} ({v})" for k, v in ev.open_vocabulary.items())
        lines += ["", f"Open-vocabulary boxes (not scored): {extra}."]
    if plots:
        lines += ["", "## Plots", ""] + [f"![{Path(p).stem}]({p})" for p in plots]
    return "\n".join(lines) + "\n"


def write_plots(ev: Evaluation3D, folder: Path) -> list[Path]:
    """plots/pr_<class>.png (one curve per distance threshold) and plots/tp_errors.png; returns the paths."""
    from matplotlib.figure import Figure

    m = ev.metrics
    paths = []
    for name in m.cfg.class_names:
        fig = Figure(figsize=(5, 4), dpi=100)
        ax = fig.add_subplot(1, 1, 1)
        for th in m.cfg.dist_ths:
            md = ev.metric_data[(name, th)]
            ax.plot(md.recall, md.precision, label=f"{th} m: AP {m.label_aps[name][th]:.3f}")
        ax.axvline(m.cfg.min_recall, color="grey", lw=0.8, ls="--")
        ax.axhline(m.cfg.min_precision, color="grey", lw=0.8, ls="--")
        ax.set(xlim=(0, 1), ylim=(0, 1.02), xlabel="recall", ylabel="precision", title=f"{name}")
        ax.legend(loc="upper right", fontsize=8)
        fig.tight_layout()
        paths.append(_save(fig, folder / f"pr_{name}.png"))
    fig = Figure(figsize=(10, 4), dpi=100)
    ax = fig.add_subplot(1, 1, 1)
    names = list(m.cfg.class_names)
    width = 0.16
    for k, metric in enumerate(TP_METRICS):
        vals = [m.label_tp_errors[n][metric] for n in names]
        vals = [0.0 if math.isnan(v) else min(v, 2.0) for v in vals]
        ax.bar([i + (k - 2) * width for i in range(len(names))], vals, width, label=TP_METRIC_SHORT[metric])
    ax.set_xticks(range(len(names)), names, rotation=30, ha="right", fontsize=8)
    ax.set(ylabel=f"error at {m.cfg.dist_th_tp} m (clipped at 2; n/a shown as 0)", title="TP errors per class")
    ax.legend(fontsize=8, ncol=5)
    fig.tight_layout()
    paths.append(_save(fig, folder / "tp_errors.png"))
    return paths


def _save(fig, path: Path) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    try:
        with atomic_path(path, fsync=False) as tmp:
            fig.savefig(tmp, format="png")
    except OSError as exc:  # pragma: no cover - disk full and the like
        raise OutputError(f"{path}: cannot write plot ({exc})") from exc
    return path
