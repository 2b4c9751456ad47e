"""PNG plots of a report: precision-recall curves per category and AP per category (matplotlib, Agg canvas).

The figures are drawn on `matplotlib.figure.Figure` with an Agg canvas, never through pyplot, so no global backend
is switched and nothing needs a display.
"""

from __future__ import annotations

import math
import textwrap
from pathlib import Path

import numpy as np

from pointglip_data.evaluate.report import EvalReport
from pointglip_data.io.atomic import atomic_path

PR_CURVES = "pr_curves.png"
AP_PER_CLASS = "ap_per_class.png"


def write_plots(report: EvalReport, folder: str | Path) -> dict[str, str]:
    """Write both plots into `folder` atomically; returns {title: file name}."""
    folder = Path(folder)
    _save(_pr_curves_figure(report), folder / PR_CURVES)
    _save(_ap_per_class_figure(report), folder / AP_PER_CLASS)
    return {"Precision-recall curves per category": PR_CURVES, "AP per category": AP_PER_CLASS}


def _pr_curves_figure(report: EvalReport):
    """One panel per category that has detections (or no ground truth); the others are named in a note."""
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    s = report.settings
    curves = report.pr_curves()  # (K, T, R)
    recall = np.asarray(s.recall_thresholds)
    ious = np.asarray(s.iou_thresholds)
    shown = [k for k, c in enumerate(report.categories) if c.num_detections > 0 or c.num_ground_truth == 0]
    n = max(len(shown), 1)
    cols = min(4, n)
    rows = math.ceil(n / cols)
    fig = Figure(figsize=(3.4 * cols, 1.2 + 2.9 * rows), dpi=100, layout="constrained")
    axes = fig.subplots(rows, cols, squeeze=False)
    for ax in axes.ravel()[len(shown) :]:
        ax.set_visible(False)
    if not shown:
        axes[0, 0].set_visible(True)
        axes[0, 0].set_axis_off()
        axes[0, 0].text(0.5, 0.5, "no category has a detection", ha="center", va="center", fontsize=11)
    styles = {"IoU 0.50": ("-", "#1f77b4"), "IoU 0.75": ("--", "#ff7f0e")}
    for ax, k in zip(axes.ravel(), shown):
        cat = report.categories[k]
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1.02)
        ax.set_xlabel("recall", fontsize=8)
        ax.set_ylabel("precision", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
        if cat.ap < 0:
            ax.set_title(f"{cat.name}: no ground truth", fontsize=9)
            continue
        best = cat.best_f1
        best_text = (
            f"  best F1 {best.counts.f1:.2f} at score {best.score_threshold:.2f}"
            if best is not None and best.score_threshold is not None
            else "  no true positive"
        )
        ax.set_title(
            f"{cat.name} ({cat.num_ground_truth:,} GT, {cat.num_detections:,} dets)\n"
            f"AP {cat.ap:.3f}  AP50 {cat.ap50:.3f}{best_text}",
            fontsize=8.5,
        )
        for iou, (style, colour) in zip((0.5, 0.75), styles.values()):
            t = np.flatnonzero(np.isclose(ious, iou))
            if t.size:
                ax.plot(recall, curves[k, t[0]], style, lw=1.3, color=colour)
        # A category with ground truth has defined precision at every threshold, so the plain mean is its AP curve.
        ax.plot(recall, curves[k].mean(axis=0), ":", lw=1.6, color="black")
        c = cat.counts
        if c.precision is not None and c.recall is not None:
            ax.plot(c.recall, c.precision, "o", ms=6, mfc="none", mec="#d62728", mew=1.6)
        if best is not None and best.score_threshold is not None:
            ax.plot(best.counts.recall, best.counts.precision, "*", ms=9, color="#2ca02c")
    handles = [Line2D([], [], ls=style, color=colour, lw=1.3) for style, colour in styles.values()]
    labels = list(styles)
    handles.append(Line2D([], [], ls=":", color="black", lw=1.6))
    labels.append(f"mean over IoU {ious[0]:.2f}:{ious[-1]:.2f} (AP)")
    handles.append(Line2D([], [], ls="none", marker="o", ms=6, mfc="none", mec="#d62728", mew=1.6))
    labels.append(f"score >= {s.score_threshold:g} (the counting threshold), IoU {s.count_iou:g}")
    handles.append(Line2D([], [], ls="none", marker="*", ms=9, color="#2ca02c"))
    labels.append("the category's F1-maximising score")
    fig.legend(handles, labels, loc="outside lower center", ncols=min(3, 2 * cols), fontsize=8.5, frameon=False)
    title = f"Precision-recall per category (area all, max dets {s.max_dets[-1]})"
    note = _hidden_note(report)
    if note:
        title += "\n" + textwrap.fill(note, width=40 * cols)
    fig.suptitle(title, fontsize=10)
    return fig


def _hidden_note(report: EvalReport) -> str | None:
    """The categories left out of the curves (ground truth, not one detection), split by prompted or not."""
    hidden = report.without_detections()
    if not hidden:
        return None
    unprompted = set(report.unprompted() or ())
    never = [n for n in hidden if n in unprompted]
    failed = [n for n in hidden if n not in unprompted]
    parts = []
    if never:
        parts.append(f"not prompted (AP 0): {', '.join(never)}")
    if failed:
        label = "prompted, no detections (AP 0)" if report.unprompted() is not None else "no detections (AP 0)"
        parts.append(f"{label}: {', '.join(failed)}")
    return "Not shown, " + "; ".join(parts)


def _ap_per_class_figure(report: EvalReport):
    from matplotlib.figure import Figure

    cats = sorted(report.categories, key=lambda c: (c.ap, c.ap50))
    unprompted = set(report.unprompted() or ())
    names = [f"{c.name} ({c.num_ground_truth:,} GT)" for c in cats]
    ap = np.array([max(c.ap, 0.0) for c in cats])
    ap50 = np.array([max(c.ap50, 0.0) for c in cats])
    fig = Figure(figsize=(8.0, 1.4 + 0.42 * max(len(cats), 1)), dpi=100, layout="constrained")
    ax = fig.subplots()
    y = np.arange(len(cats))
    ax.barh(y + 0.2, ap50, height=0.4, color="#9ecae1", label="AP50 (IoU 0.50)")
    ax.barh(y - 0.2, ap, height=0.4, color="#3182bd", label="AP (IoU 0.50:0.95)")
    for yi, c in zip(y, cats):
        if c.ap < 0:
            ax.text(0.01, float(yi), "no ground truth", va="center", fontsize=7.5)
            continue
        if c.num_detections == 0:
            why = "not prompted" if c.name in unprompted else "no detections"
            ax.text(0.01, float(yi), f"{why}: AP 0", va="center", fontsize=7.5, color="#666666")
            continue
        ax.text(max(c.ap50, 0.0) + 0.01, yi + 0.2, f"AP50 {c.ap50:.3f}", va="center", fontsize=7.5)
        ax.text(max(c.ap, 0.0) + 0.01, yi - 0.2, f"AP {c.ap:.3f}", va="center", fontsize=7.5)
    ax.set_yticks(y, names, fontsize=8)
    ax.set_ylim(-0.6, len(cats) - 0.4)
    top = max(float(ap50.max(initial=0.0)), float(ap.max(initial=0.0)))
    ax.set_xlim(0, min(1.0, top) * 1.25 + 0.08 if top > 0 else 1.0)
    ax.set_xlabel("average precision")
    title = "AP and AP50 per category"
    if report.ap >= 0:
        title += f" (mean AP {report.ap:.3f}, AP50 {report.ap50:.3f} over {len(cats)} categories)"
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8, loc="lower right")
    ax.grid(axis="x", alpha=0.3)
    return fig


def _save(fig, path: Path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
