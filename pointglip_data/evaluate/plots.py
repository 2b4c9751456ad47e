"""PNG plots of a report: precision-recall curves per category and AP per category (matplotlib, Agg canvas).

The figures are drawn on `matplotlib.figure.Figure` with an Agg canvas, never through pyplot, so no global backend
is switched and nothing needs a display.
"""

from __future__ import annotations

import math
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


def _pr_curves_figure(report: EvalReport):  # noqa: ANN202 - matplotlib Figure
    from matplotlib.figure import Figure

    curves = report.pr_curves()  # (K, T, R)
    recall = np.asarray(report.settings.recall_thresholds)
    ious = np.asarray(report.settings.iou_thresholds)
    k = max(len(report.categories), 1)
    cols = min(4, k)
    rows = math.ceil(k / cols)
    fig = Figure(figsize=(3.2 * cols, 2.8 * rows), dpi=100, layout="constrained")
    axes = fig.subplots(rows, cols, squeeze=False)
    for ax in axes.ravel()[len(report.categories) :]:
        ax.set_visible(False)
    for ax, cat, pr in zip(axes.ravel(), report.categories, curves):
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1.02)
        ax.set_xlabel("recall", fontsize=8)
        ax.set_ylabel("precision", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
        if cat.ap < 0:
            ax.set_title(f"{cat.name}: no ground truth", fontsize=9)
            continue
        ax.set_title(f"{cat.name}  AP={cat.ap:.3f}", fontsize=9)
        for iou, style in ((0.5, "-"), (0.75, "--")):
            t = np.flatnonzero(np.isclose(ious, iou))
            if t.size:
                ax.plot(recall, pr[t[0]], style, lw=1.3, label=f"IoU={iou:.2f}")
        # A category with ground truth has defined precision at every threshold, so the plain mean is its AP curve.
        ax.plot(recall, pr.mean(axis=0), ":", lw=1.6, color="black", label=f"mean IoU {ious[0]:.2f}:{ious[-1]:.2f}")
        ax.legend(fontsize=6, loc="lower left")
    fig.suptitle(f"Precision-recall (area all, max dets {report.settings.max_dets[-1]})", fontsize=11)
    return fig


def _ap_per_class_figure(report: EvalReport):  # noqa: ANN202 - matplotlib Figure
    from matplotlib.figure import Figure

    cats = sorted(report.categories, key=lambda c: c.ap)
    names = [c.name for c in cats]
    ap = np.array([max(c.ap, 0.0) for c in cats])
    ap50 = np.array([max(c.ap50, 0.0) for c in cats])
    fig = Figure(figsize=(7.5, 1.2 + 0.32 * max(len(cats), 1)), dpi=100, layout="constrained")
    ax = fig.subplots()
    y = np.arange(len(cats))
    ax.barh(y + 0.2, ap50, height=0.4, color="#9ecae1", label="AP50")
    ax.barh(y - 0.2, ap, height=0.4, color="#3182bd", label="AP (IoU 0.50:0.95)")
    for yi, c in zip(y, cats):
        text = "no ground truth" if c.ap < 0 else f"{c.ap:.3f}"
        ax.text(max(c.ap, 0.0) + 0.01, yi - 0.2, text, va="center", fontsize=7)
    ax.set_yticks(y, names, fontsize=8)
    ax.set_xlim(0, 1.08)
    ax.set_xlabel("average precision")
    ax.set_title(f"AP per category (mean AP {report.ap:.3f})" if report.ap >= 0 else "AP per category")
    ax.legend(fontsize=8, loc="lower right")
    ax.grid(axis="x", alpha=0.3)
    return fig


def _save(fig, path: Path) -> None:  # noqa: ANN001 - matplotlib Figure
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
