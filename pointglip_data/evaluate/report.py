"""The evaluation report: frozen records, their JSON form (schemas/report.schema.json) and the Markdown summary."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from pointglip_data import __version__
from pointglip_data.evaluate.settings import EvalSettings
from pointglip_data.evaluate.summary import STAT_NAMES

if TYPE_CHECKING:  # the records of --analyze, --bootstrap and the gates: imported only where they are made
    from pointglip_data.evaluate.analysis import Analysis
    from pointglip_data.evaluate.bootstrap import BootstrapResult
    from pointglip_data.evaluate.gates import GateResult
    from pointglip_data.evaluate.slices import SliceResult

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
class OperatingPoint:
    """Counts at the score threshold that maximises F1 (IoU settings.count_iou): the detector's best single cut.

    score_threshold None: no cut gives a true positive, so the best is to count nothing (TP 0, FP 0, FN all).
    """

    score_threshold: float | None
    counts: Counts

    def to_dict(self) -> dict[str, Any]:
        return {"score_threshold": self.score_threshold, **self.counts.to_dict()}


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
    best_f1: OperatingPoint | None = None  # this category's own F1-maximising score

    def to_dict(self) -> dict[str, Any]:
        out = {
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
        if self.best_f1 is not None:
            out["best_f1"] = self.best_f1.to_dict()
        return out


@dataclass(frozen=True, eq=False)
class EvalReport:
    """What `evaluate` returns.

    stats: the 12 COCO numbers in pycocotools' order (STAT_NAMES). precision / scores: (T, R, K, A, M) and recall:
    (T, K, A, M) float64, pycocotools' `eval` arrays over settings.iou_thresholds, recall_thresholds, the evaluated
    categories (in `categories` order), area ranges and max_dets. counts: TP/FP/FN summed over categories at
    settings.score_threshold; best_f1: the same at the one score threshold that maximises F1 over all categories.
    provenance: what produced the inputs (`inputs_provenance`: file hashes and detect's sidecar), when known.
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
    best_f1: OperatingPoint | None = None
    provenance: dict[str, Any] | None = None
    gates: tuple[GateResult, ...] = ()  # `--fail-under` gates checked on this report (report.json `gates`)
    analysis: Analysis | None = None  # `--analyze`: TIDE error types, confusion matrix, per-image counts
    bootstrap: BootstrapResult | None = None  # `--bootstrap`: percentile intervals over images
    slices: tuple[SliceResult, ...] = ()  # `--slice-by`: the statistics per value of image fields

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

    @property
    def detect_record(self) -> dict[str, Any] | None:
        """detect's sidecar of the results (backend, checkpoint, prompt, prompted classes), when it was found."""
        return (self.provenance or {}).get("detect")

    def without_detections(self) -> tuple[str, ...]:
        """Evaluated categories with ground truth but not one detection: each scores AP 0 in the mean."""
        return tuple(c.name for c in self.categories if c.num_detections == 0 and c.num_ground_truth > 0)

    def unprompted(self) -> tuple[str, ...] | None:
        """Evaluated categories with ground truth that the detector was never asked for (None: no detect record)."""
        record = self.detect_record
        if record is None:
            return None
        prompted = {c["name"] for c in record["classes"]}
        return tuple(c.name for c in self.categories if c.name not in prompted and c.num_ground_truth > 0)

    def coverage_warning(self) -> str | None:
        """One line when the mean covers classes the results never tried (prompted only some of the ground truth's
        classes, or, without a detect record, detected only some of them), saying how to restrict; else None."""
        unprompted = self.unprompted()
        scored = [c for c in self.categories if c.num_ground_truth > 0]
        if unprompted is not None:
            if not unprompted:
                return None
            kept = [c.name for c in scored if c.name not in unprompted]
            what = f"was prompted for {len(kept)} of the {len(scored)} evaluated ground-truth classes"
            missing, fix, tail = unprompted, "--prompted-only", "the classes it was asked for"
        else:
            missing = self.without_detections()
            if not missing or len(missing) == len(scored):
                return None
            kept = [c.name for c in scored if c.name not in missing]
            what = f"has detections for only {len(kept)} of the {len(scored)} evaluated ground-truth classes"
            fix, tail = None, "the classes it detected"
        arg = ",".join(kept)
        arg = f'"{arg}"' if " " in arg else arg
        restrict = f"{fix} or --categories {arg}" if fix else f"--categories {arg}"
        shown = ", ".join(missing[:6]) + (f" and {len(missing) - 6} more" if len(missing) > 6 else "")
        return (
            f"{self.results} {what}: the {len(missing)} others ({shown}) score AP 0 and pull the mean down; "
            f"{restrict} scores only {tail}"
        )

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
            "best_f1": None if self.best_f1 is None else {"iou": self.settings.count_iou, **self.best_f1.to_dict()},
            "categories": [c.to_dict() for c in self.categories],
            "provenance": self.provenance,
        }
        if self.gates:
            out["gates"] = [g.to_dict() for g in self.gates]
        if self.analysis is not None:
            out["analysis"] = self.analysis.to_dict()
        if self.slices:
            out["slices"] = [x.to_dict() for x in self.slices]
        if self.bootstrap is not None:
            out["bootstrap"] = self.bootstrap.to_dict(
                [c.id for c in self.categories], [c.name for c in self.categories]
            )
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
    """report.md: the summary, the counts, a per-category table, the plots, the settings and the inputs' provenance."""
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
    ]
    warning = report.coverage_warning()
    if warning:
        lines.append(f"- **Warning**: {warning}.")
    lines += [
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
    if report.bootstrap is not None:
        lines += bootstrap_markdown(report)
    c, b = report.counts, report.best_f1
    lines += [
        "",
        f"## Counts at IoU >= {s.count_iou:g}",
        "",
        f"A detection is a true positive when its IoU with a still unmatched ground-truth box is >= {s.count_iou:g}"
        " (pycocotools' greedy matching, highest score first), and it is counted only when its score is at least the"
        f" threshold. The fixed threshold {s.score_threshold:g} (`--score-threshold`) suits calibrated scores; the"
        " F1-maximising threshold is the best that any single threshold does on these results.",
        "",
        "| Score threshold | TP | FP | FN | Precision | Recall | F1 |",
        "|---|---:|---:|---:|---:|---:|---:|",
        _counts_row(f"{s.score_threshold:g} (fixed)", c),
    ]
    if b is not None:
        lines.append(_counts_row(f"{_threshold(b.score_threshold)} (maximises F1)", b.counts))
    lines += [
        "",
        "## Per category",
        "",
        f"TP / FP / FN at score >= {s.score_threshold:g}; best F1: the category's F1 at its own best threshold.",
        "",
        "| Category | id | GT | Dets | AP | AP50 | AP75 | AR100 | TP | FP | FN | best F1 | at score |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in report.categories:
        bf = r.best_f1
        at = "-" if bf is None or bf.score_threshold is None else f"{bf.score_threshold:.4g}"
        best = f"{_num(bf.counts.f1) if bf is not None else '-'} | {at}"
        lines.append(
            f"| {r.name} | {r.id} | {r.num_ground_truth:,} | {r.num_detections:,} | {_num(r.ap)} | {_num(r.ap50)} "
            f"| {_num(r.ap75)} | {_num(r.ar100)} | {r.counts.tp:,} | {r.counts.fp:,} | {r.counts.fn:,} | {best} |"
        )
    lines += ["", "A value of `-` means undefined: the category has no counted ground truth (pycocotools: -1)."]
    missing = report.without_detections()
    if missing:
        lines.append(f"Categories without a single detection (AP 0): {', '.join(missing)}.")
    if plots:
        lines += ["", "## Plots", ""]
        lines += [f"![{title}]({path})" for title, path in plots.items()]
    if report.slices:
        lines += [
            "",
            "## Slices (image fields)",
            "",
            "Each row: the statistics on the images with that value (ground truth and detections alike).",
            "",
            "| field | value | images | GT | dets | AP | AP50 | AP75 | AR100 |",
            "|---|---|---:|---:|---:|---:|---:|---:|---:|",
        ]
        lines += [
            f"| {x.field} | {x.value} | {x.num_images:,} | {x.num_ground_truth:,} | {x.num_detections:,} "
            f"| {_num(x.stats[0])} | {_num(x.stats[1])} | {_num(x.stats[2])} | {_num(x.stats[8])} |"
            for x in report.slices
        ]
    if report.analysis is not None:
        lines += analysis_markdown(report.analysis)
    names = {r.id: r.name for r in report.categories}
    lines += [
        "",
        "## Settings",
        "",
        f"- IoU thresholds: {', '.join(f'{t:.2f}' for t in s.iou_thresholds)}",
        f"- Recall points: {len(s.recall_thresholds)} from {s.recall_thresholds[0]:g} to {s.recall_thresholds[-1]:g}",
        f"- Max detections per image and category: {', '.join(str(m) for m in s.max_dets)}",
        "- Area ranges (ground-truth `area`): "
        + ", ".join(f"{label} [{lo:g}, {hi:g}]" for label, lo, hi in s.area_ranges),
        "- Categories: "
        + (
            f"all {len(report.categories)} of the ground truth"
            if s.category_ids is None
            else ", ".join(f"{names.get(i, i)} ({i})" for i in s.category_ids)
        ),
        "",
    ]
    lines += _provenance_lines(report)
    return "\n".join(lines)


def bootstrap_markdown(report: EvalReport) -> list[str]:
    """report.md's `--bootstrap` section: the intervals of AP, AP50, AP75 and of each class's AP."""
    bs = report.bootstrap
    if bs is None:
        return []
    st = bs.settings
    pct = f"{st.confidence * 100:g}%"
    lines = [
        "",
        f"## Confidence intervals ({pct}, bootstrap over images)",
        "",
        f"{st.replicates:,} replicates drawing the {report.num_images:,} images with replacement (seed {st.seed});"
        " percentile intervals.",
        "",
        f"| metric | value | {pct} interval |",
        "|---|---:|---|",
    ]
    for name, iv in bs.metrics.items():
        lines.append(f"| {name} | {_num(report.summary[name])} | {_interval(iv.low, iv.high)} |")
    lines += ["", f"| class | AP | {pct} interval |", "|---|---:|---|"]
    for c, iv in zip(report.categories, bs.classes):
        lines.append(f"| {c.name} | {_num(c.ap)} | {_interval(iv.low, iv.high)} |")
    return lines


def _interval(low: float | None, high: float | None) -> str:
    return "-" if low is None or high is None else f"[{low:.4f}, {high:.4f}]"


def analysis_markdown(a: Analysis, *, max_matrix_classes: int = 20) -> list[str]:
    """report.md's `--analyze` sections: TIDE's error types, the confusion matrix, the worst images."""
    from pointglip_data.evaluate.tide import ERROR_NAMES, MAIN_ERRORS, SPECIAL_ERRORS  # only with --analyze

    t, c = a.tide, a.confusion
    lines = [
        "",
        "## Error analysis (TIDE)",
        "",
        f"TIDE's own AP at IoU {t.settings.pos_threshold:g}: {_num(t.ap)} (its matching and AP differ from COCO's in"
        " small ways, docs/evaluate.md). dAP: the AP TIDE gains by fixing only that type of error (Bolya et al.,"
        f" ECCV 2020; equal to tidecv). Background IoU {t.settings.background_threshold:g}, at most"
        f" {t.settings.max_dets} detections per image.",
        "",
        "| error type | | dAP | count |",
        "|---|---|---:|---:|",
    ]
    lines += [f"| {ERROR_NAMES[k]} | {k} | {t.main[k] * 100:.2f} | {t.counts[k]:,} |" for k in MAIN_ERRORS]
    lines += [f"| {ERROR_NAMES[k]} | {k} | {t.special[k] * 100:.2f} | |" for k in SPECIAL_ERRORS]
    lines += ["", "dAP in AP points (percent), as TIDE prints them."]
    k = len(c.labels) - 1
    lines += [
        "",
        f"## Confusion matrix (IoU >= {c.iou:g}, score >= {c.score_threshold:g})",
        "",
        "Rows: ground-truth class, columns: detected class; the last row holds false positives on no box of another"
        " class, the last column boxes nothing matched.",
        "",
    ]
    if k <= max_matrix_classes:
        lines.append("| GT \\ detected | " + " | ".join(c.labels) + " |")
        lines.append("|---|" + "---:|" * len(c.labels))
        for name, row in zip(c.labels, c.counts.tolist()):
            lines.append(f"| {name} | " + " | ".join(f"{v:,}" for v in row) + " |")
    else:
        off = [(int(c.counts[g, d]), g, d) for g in range(k) for d in range(k) if g != d and c.counts[g, d]]
        off.sort(key=lambda x: (-x[0], x[1], x[2]))
        lines += ["| ground truth | detected as | count |", "|---|---|---:|"]
        lines += [f"| {c.labels[g]} | {c.labels[d]} | {n:,} |" for n, g, d in off[:20]]
    worst = a.images.worst(a.settings.worst_images)
    if worst.size:
        im = a.images
        lines += [
            "",
            f"## Worst images ({worst.size} by missed + false boxes, at the counts' operating point)",
            "",
            "| image id | TP | FP | FN |",
            "|---:|---:|---:|---:|",
        ]
        lines += [
            f"| {int(im.image_ids[i])} | {int(im.tp[i]):,} | {int(im.fp[i]):,} | {int(im.fn[i]):,} |" for i in worst
        ]
    return lines


def _provenance_lines(report: EvalReport) -> list[str]:
    prov = report.provenance or {}
    lines = ["## Inputs and provenance", ""]
    gt_sha, res_sha = prov.get("ground_truth_sha256"), prov.get("results_sha256")
    lines.append(f"- Ground truth: `{report.ground_truth}`" + (f", SHA-256 `{gt_sha}`" if gt_sha else ""))
    lines.append(f"- Results: `{report.results}`" + (f", SHA-256 `{res_sha}`" if res_sha else ""))
    record = report.detect_record
    if record is None:
        lines.append(
            "- Produced by: unknown (no `pointglip detect` record `<results>.meta.json` beside the results file)"
        )
    else:
        produced = (
            f"- Produced by: detection with pointglip-data {record['toolkit_version']}, backend `{record['backend']}`"
        )
        if record.get("checkpoint"):
            produced += f", checkpoint `{record['checkpoint']}`"
        if record.get("weights"):
            produced += f", weights `{record['weights']}`"
        lines.append(produced)
        if record.get("images"):
            lines.append(f"- Run on the images of: `{record['images']}` ({record.get('num_images') or 0:,} images)")
        lines.append(f"- Prompt: `{record['prompt']}`" if record.get("prompt") else "- Prompt: the default classes")
        lines.append("- Prompted classes: " + ", ".join(f"{c['name']} ({c['category_id']})" for c in record["classes"]))
        if record.get("settings"):
            lines.append("- Detect settings: " + ", ".join(f"{k} {v}" for k, v in record["settings"].items()))
    lines.append("")
    return lines


def _counts_row(label: str, c: Counts) -> str:
    return f"| {label} | {c.tp:,} | {c.fp:,} | {c.fn:,} | {_num(c.precision)} | {_num(c.recall)} | {_num(c.f1)} |"


def _threshold(score: float | None) -> str:
    return "none (no true positive)" if score is None else f"{score:.4g}"


def _num(v: float | None) -> str:
    if v is None or v < 0:
        return "-"
    return f"{v:.4f}"
