"""The evaluation report: frozen records, their JSON form (schemas/report.schema.json) and the Markdown summary."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from pointglip_data import __version__
from pointglip_data.evaluate.settings import EvalSettings
from pointglip_data.evaluate.summary import STAT_NAMES

REPORT_FORMAT = "pointglip-eval-report"
REPORT_VERSION = 1


def stat_labels(settings: EvalSettings) -> tuple[str, ...]:
    """pycocotools' description of each of the 12 statistics under `settings` (as its summary printout reads)."""
    t = settings.iou_thresholds
    span = f"{t[0]:0.2f}:{t[-1]:0.2f}"
    m0, m1, m2 = settings.max_dets[:3]
    rows = [
        ("AP", span, "all", 100),
        ("AP", "0.50", "all", m2),
        ("AP", "0.75", "all", m2),
        ("AP", span, "small", m2),
        ("AP", span, "medium", m2),
        ("AP", span, "large", m2),
        ("AR", span, "all", m0),
        ("AR", span, "all", m1),
        ("AR", span, "all", m2),
        ("AR", span, "small", m2),
        ("AR", span, "medium", m2),
        ("AR", span, "large", m2),
    ]
    return tuple(f"{kind} @[IoU={iou} | area={area} | maxDets={m}]" for kind, iou, area, m in rows)


@dataclass(frozen=True)
class Counts:
    """True positives, false positives and false negatives at one (IoU, score) operating point.

    precision = tp / (tp + fp), recall = tp / (tp + fn), f1 their harmonic mean; None where the ratio is 0/0.
    """

    tp: int
    fp: int
    fn: int
    precision: float | None
    recall: float | None
    f1: float | None

    @classmethod
    def of(cls, tp: int, fp: int, fn: int) -> Counts:
        precision = tp / (tp + fp) if tp + fp else None
        recall = tp / (tp + fn) if tp + fn else None
        f1 = 2 * tp / (2 * tp + fp + fn) if tp + fp + fn else None
        return cls(tp=tp, fp=fp, fn=fn, precision=precision, recall=recall, f1=f1)

    def to_dict(self) -> dict[str, Any]:
        return {
            "tp": self.tp,
            "fp": self.fp,
            "fn": self.fn,
            "precision": self.precision,
            "recall": self.recall,
            "f1": self.f1,
        }


@dataclass(frozen=True)
class CategoryResult:
    """One category: AP (IoU 0.50:0.95), AP50, AP75 and AR100 as pycocotools' summary would give them for this
    category alone (-1 when it has no counted ground truth), plus counts at the report's operating point."""

    id: int
    name: str
    num_ground_truth: int
    num_detections: int
    ap: float
    ap50: float
    ap75: float
    ar100: float
    counts: Counts

    def to_dict(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "name": self.name,
            "num_ground_truth": self.num_ground_truth,
            "num_detections": self.num_detections,
            "AP": self.ap,
            "AP50": self.ap50,
            "AP75": self.ap75,
            "AR100": self.ar100,
            **self.counts.to_dict(),
        }


@dataclass(frozen=True, eq=False)
class EvalReport:
    """What `evaluate` returns.

    stats: the 12 COCO numbers in pycocotools' order (STAT_NAMES). precision / scores: (T, R, K, A, M) and recall:
    (T, K, A, M) float64, pycocotools' `eval` arrays over settings.iou_thresholds, recall_thresholds, the evaluated
    categories (in `categories` order), area ranges and max_dets. counts: TP/FP/FN summed over categories.
    """

    settings: EvalSettings
    stats: tuple[float, ...]
    categories: tuple[CategoryResult, ...]
    counts: Counts
    precision: np.ndarray
    recall: np.ndarray
    scores: np.ndarray
    ground_truth: str
    results: str
    num_images: int
    num_ground_truth: int
    num_detections: int
    num_skipped: int
    skipped_examples: tuple[str, ...]
    seconds: float  # wall time of the evaluation (not written to report.json, whose bytes depend only on inputs)

    @property
    def summary(self) -> dict[str, float]:
        """The 12 statistics by name: AP, AP50, AP75, AP_small, ..., AR_large."""
        return dict(zip(STAT_NAMES, self.stats))

    @property
    def ap(self) -> float:
        return self.stats[0]

    @property
    def ap50(self) -> float:
        return self.stats[1]

    @property
    def ap75(self) -> float:
        return self.stats[2]

    def category(self, key: int | str) -> CategoryResult:
        """The result for a category id or name (KeyError if it was not evaluated)."""
        for c in self.categories:
            if c.id == key or c.name == key:
                return c
        raise KeyError(key)

    def pr_curves(self, area: int = 0, max_det: int = -1) -> np.ndarray:
        """(K, T, R) precision at each recall threshold, per category and IoU threshold (area range and max_dets
        by index; defaults: the first range and the largest cap, as pycocotools' AP uses)."""
        return np.transpose(self.precision[:, :, :, area, max_det], (2, 0, 1))

    def to_dict(self, *, curves: bool = True) -> dict[str, Any]:
        """The report as JSON-ready data (the layout of report.json and of `pointglip evaluate --json`)."""
        out: dict[str, Any] = {
            "format": REPORT_FORMAT,
            "version": REPORT_VERSION,
            "toolkit_version": __version__,
            "inputs": {
                "ground_truth": self.ground_truth,
                "results": self.results,
                "num_images": self.num_images,
                "num_ground_truth": self.num_ground_truth,
                "num_detections": self.num_detections,
                "num_skipped_invalid": self.num_skipped,
                "skipped_examples": list(self.skipped_examples),
            },
            "settings": self.settings.to_dict(),
            "summary": self.summary,
            "counts": {
                "iou": self.settings.count_iou,
                "score_threshold": self.settings.score_threshold,
                **self.counts.to_dict(),
            },
            "categories": [c.to_dict() for c in self.categories],
        }
        if curves:
            curves_khr = self.pr_curves()
            out["curves"] = {
                "area_range": self.settings.area_ranges[0][0],
                "max_dets": self.settings.max_dets[-1],
                "iou_thresholds": list(self.settings.iou_thresholds),
                "recall_thresholds": list(self.settings.recall_thresholds),
                "precision": [
                    {"category_id": c.id, "precision": curves_khr[k].tolist()} for k, c in enumerate(self.categories)
                ],
            }
        return out


def render_markdown(report: EvalReport, plots: dict[str, str] | None = None) -> str:
    """report.md: the summary, the counts, a per-category table, the plots and the settings."""
    s = report.settings
    lines = [
        "# Detection evaluation report",
        "",
        f"- Ground truth: `{report.ground_truth}` ({report.num_images:,} images, "
        f"{report.num_ground_truth:,} boxes in the evaluated categories)",
        f"- Results: `{report.results}` ({report.num_detections:,} detections in the evaluated categories"
        + (f"; {report.num_skipped:,} invalid entries skipped" if report.num_skipped else "")
        + ")",
        f"- Evaluated with pointglip-data {__version__}: identical to pycocotools COCOeval (iouType bbox).",
        "",
        "## Summary",
        "",
        "| Metric | pycocotools summary line | Value |",
        "|---|---|---:|",
    ]
    lines += [
        f"| {name} | {label.replace('|', chr(92) + '|')} | {_num(v)} |"  # a bare | would split the table cell
        for name, label, v in zip(STAT_NAMES, stat_labels(s), report.stats)
    ]
    c = report.counts
    lines += [
        "",
        f"## Counts at IoU >= {s.count_iou:g} and score >= {s.score_threshold:g}",
        "",
        "| TP | FP | FN | Precision | Recall | F1 |",
        "|---:|---:|---:|---:|---:|---:|",
        f"| {c.tp:,} | {c.fp:,} | {c.fn:,} | {_num(c.precision)} | {_num(c.recall)} | {_num(c.f1)} |",
        "",
        "## Per category",
        "",
        "| Category | id | GT | Dets | AP | AP50 | AP75 | AR100 | TP | FP | FN |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in report.categories:
        lines.append(
            f"| {r.name} | {r.id} | {r.num_ground_truth:,} | {r.num_detections:,} | {_num(r.ap)} | {_num(r.ap50)} "
            f"| {_num(r.ap75)} | {_num(r.ar100)} | {r.counts.tp:,} | {r.counts.fp:,} | {r.counts.fn:,} |"
        )
    lines += ["", "A value of `-` means undefined: the category has no counted ground truth (pycocotools: -1)."]
    if plots:
        lines += ["", "## Plots", ""]
        lines += [f"![{title}]({path})" for title, path in plots.items()]
    lines += [
        "",
        "## Settings",
        "",
        f"- IoU thresholds: {', '.join(f'{t:.2f}' for t in s.iou_thresholds)}",
        f"- Recall points: {len(s.recall_thresholds)} from {s.recall_thresholds[0]:g} to {s.recall_thresholds[-1]:g}",
        f"- Max detections per image and category: {', '.join(str(m) for m in s.max_dets)}",
        "- Area ranges (ground-truth `area`): "
        + ", ".join(f"{label} [{lo:g}, {hi:g}]" for label, lo, hi in s.area_ranges),
        f"- Categories: {'all' if s.category_ids is None else ', '.join(str(i) for i in s.category_ids)}",
        "",
    ]
    return "\n".join(lines)


def _num(v: float | None) -> str:
    if v is None or v < 0:
        return "-"
    return f"{v:.4f}"
