"""`pointglip evaluate`: COCO bbox mAP identical to pycocotools, with per-class tables, counts and a report folder."""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

import typer

from pointglip_data.cli import options
from pointglip_data.cli.console import make_table, print_json, progress_bar, stdout
from pointglip_data.errors import GateFailedError, UsageError

HELP = """Score COCO detections against COCO ground truth: the 12 COCO numbers, identical to pycocotools' COCOeval
(iouType bbox), per-class AP / AP50 / AP75 / AR100, and TP / FP / FN at one IoU and score threshold.

\b
  --gt        a COCO ground-truth file (e.g. convert's coco_val.json, or any COCO file)
  --results   a list of {image_id, category_id, bbox: \\[x, y, w, h], score}
  --out       a report folder: report.json (schemas/report.schema.json), report.md,
              plots/pr_curves.png and plots/ap_per_class.png

The mean AP averages over every evaluated ground-truth class, so results prompted for only some classes score 0 on
the rest (as pycocotools does). `pointglip detect` writes what it was asked for beside its results
(dets.json.meta.json); --prompted-only evaluates just those classes, --categories any list. Without either,
results covering only some classes get a warning.

Bad result entries (unknown image or category, NaN or infinite values, negative sizes, missing fields) stop the
run with the entry's index and field; --skip-invalid drops them and reports how many.
CI: --fail-under AP50=0.30,AP=0.2 exits 10 when a metric is below its bound (after writing every output);
--summary-md FILE writes a Markdown summary (also appended to $GITHUB_STEP_SUMMARY when set), --junit FILE JUnit
XML with one test case per gate.
Example: pointglip evaluate --gt out/coco_val.json --results dets.json --out report --prompted-only
"""


def register(app: typer.Typer) -> None:
    """Add this stage's commands to `app`."""
    app.command("evaluate", help=HELP, no_args_is_help=True)(evaluate_command)


def evaluate_command(
    gt: Path = typer.Option(..., "--gt", help="COCO ground-truth file.", show_default=False),
    results: Path = typer.Option(
        ..., "--results", help="COCO results file (a JSON list of detections).", show_default=False
    ),
    out: Path | None = typer.Option(
        None, "--out", help="Report folder to write (nothing is written without it).", show_default=False
    ),
    categories: str | None = typer.Option(
        None,
        "--categories",
        help="Evaluate only these categories: names or ids, comma list (e.g. car,truck or 1,3).",
        show_default=False,
    ),
    prompted_only: bool = typer.Option(
        False,
        "--prompted-only",
        help="Evaluate only the classes detect was prompted for (read from the results' .meta.json record).",
    ),
    iou_thresholds: str | None = typer.Option(
        None,
        "--iou-thresholds",
        help="IoU thresholds, comma list (default: COCO's 0.50:0.05:0.95).",
        show_default=False,
    ),
    max_dets: str = typer.Option(
        "1,10,100", "--max-dets", help="Detection caps per image and category (three or more)."
    ),
    score_threshold: float = typer.Option(
        0.5,
        "--score-threshold",
        help="Score from which detections are counted as TP/FP (the F1-maximising score is reported too).",
    ),
    count_iou: float = typer.Option(0.5, "--count-iou", help="IoU at which TP/FP/FN are counted."),
    skip_invalid: bool = typer.Option(
        False, "--skip-invalid", help="Drop invalid result entries (with a count) instead of failing."
    ),
    plots: bool = typer.Option(True, "--plots/--no-plots", help="Write the PNG plots into --out."),
    analyze: bool = typer.Option(
        False,
        "--analyze",
        help="Error analysis: TIDE's error types with their dAP, the confusion matrix, per-image TP/FP/FN and the "
        "worst images (into report.json / report.md and the tables).",
    ),
    bootstrap: int | None = typer.Option(
        None,
        "--bootstrap",
        help="Percentile intervals over images for AP, AP50, AP75 and each class's AP from N replicates "
        "(1..100000; ~7 ms each at 5,000 images).",
        show_default=False,
    ),
    seed: int | None = typer.Option(
        None, options.SEED_FLAG, help="Seed of --bootstrap's draws (default 0): a seed gives the same intervals."
    ),
    slice_by: str | None = typer.Option(
        None,
        "--slice-by",
        help="Image fields, comma list (e.g. camera,scene_name): the 12 statistics on each value's images.",
        show_default=False,
    ),
    fail_under: str | None = typer.Option(
        None,
        "--fail-under",
        help="Gates: METRIC=VALUE comma list (e.g. AP50=0.30,AP=0.2); exit 10 if a metric is below its value.",
        show_default=False,
    ),
    summary_md: Path | None = options.summary_md(),
    junit: Path | None = options.junit(),
    overwrite: bool = options.overwrite("Replace a report already in --out."),
    json_out: bool = options.json_out("Print the report as JSON on stdout (no tables)."),
    quiet: bool = options.quiet("Print nothing but warnings and errors."),
) -> None:
    from pointglip_data.evaluate import EvalSettings, evaluate_arrays, load_detections, load_ground_truth
    from pointglip_data.evaluate.ci import check_ci_paths, evaluate_markdown, junit_xml, write_ci_outputs
    from pointglip_data.evaluate.evaluator import resolve_categories
    from pointglip_data.evaluate.gates import check_fail_under, failed_message, parse_gates
    from pointglip_data.evaluate.provenance import inputs_provenance
    from pointglip_data.evaluate.settings import COCO_IOU_THRESHOLDS
    from pointglip_data.evaluate.writer import check_report_folder, write_report

    if prompted_only and categories is not None:
        raise UsageError("--prompted-only and --categories exclude each other")

    ious = COCO_IOU_THRESHOLDS if iou_thresholds is None else _floats(iou_thresholds, "--iou-thresholds")
    settings = EvalSettings(
        iou_thresholds=ious,
        max_dets=_ints(max_dets, "--max-dets"),
        score_threshold=score_threshold,
        count_iou=count_iou,
    )
    gates = parse_gates(fail_under, "fail_under")
    if seed is not None and bootstrap is None:
        raise UsageError("--seed only applies with --bootstrap N")
    boot = None
    if bootstrap is not None:
        from pointglip_data.evaluate.bootstrap import BootstrapSettings

        boot = BootstrapSettings(bootstrap, **({} if seed is None else {"seed": seed}))
    if boot is not None and 100 not in settings.max_dets:
        raise UsageError(f"--bootstrap needs 100 among --max-dets (AP's cap), got {max_dets}")
    check_ci_paths(summary_md, junit)
    if out is not None:
        check_report_folder(out, overwrite=overwrite)  # before the work, not after it
    show_progress = not (quiet or json_out) and sys.stderr.isatty()
    steps = 4 if out is not None else 3
    with progress_bar(show_progress) as progress:
        task = progress.add_task("evaluate: ground truth", total=steps)
        started = time.perf_counter()
        truth = load_ground_truth(gt)
        progress.update(task, advance=1, description="evaluate: results")
        dets = load_detections(results, truth, skip_invalid=skip_invalid)
        provenance, notes = inputs_provenance(gt, results)
        for note in notes:
            warn(note)
        if prompted_only:
            names = _prompted_names(provenance["detect"], results, truth, notes)
        else:
            names = None if categories is None else [c.strip() for c in categories.split(",") if c.strip()]
        if names is not None:
            settings = dataclasses.replace(settings, category_ids=resolve_categories(truth, names))
        slice_values = None
        if slice_by is not None:
            from pointglip_data.evaluate.slices import image_field_values, parse_fields

            slice_values = image_field_values(gt, truth.image_ids, parse_fields(slice_by))
        progress.update(task, advance=1, description="evaluate: matching")
        analysis = None
        if analyze:
            from pointglip_data.evaluate.analysis import AnalysisSettings

            analysis = AnalysisSettings()
        report = evaluate_arrays(
            truth, dets, settings, started=started, analysis=analysis, bootstrap=boot, slices=slice_values
        )
        report = dataclasses.replace(report, provenance=provenance)
        report = dataclasses.replace(report, gates=check_fail_under(gates, report.summary))
        coverage = report.coverage_warning()
        if coverage:
            warn(coverage)
        progress.update(task, advance=1, description="evaluate: writing report")
        files = write_report(report, out, plots=plots, overwrite=overwrite) if out is not None else None
        progress.update(task, advance=1 if out is not None else 0, description="evaluate: done")
    # The summary also goes to $GITHUB_STEP_SUMMARY when that is set (nothing is written without either).
    write_ci_outputs(
        evaluate_markdown(report),
        junit_xml("pointglip.evaluate", report.gates, seconds=report.seconds),
        summary_md=summary_md,
        junit_path=junit,
    )
    if json_out:
        print_json(report.to_dict())
    elif not quiet:
        _print_tables(report, files.json.parent if files else None)
    failed = failed_message(report.gates)
    if failed:
        raise GateFailedError(failed)


def _prompted_names(record: dict | None, results: Path, truth, notes: list[str]) -> list[str]:
    """The prompted classes that the ground truth has (by name), for --prompted-only."""
    from pointglip_data.evaluate.provenance import prompted_names, sidecar_path

    if record is None:
        why = notes[0] if notes else f"{sidecar_path(results)}: not found"
        raise UsageError(
            f"--prompted-only needs the record `pointglip detect` writes beside its results ({why}); "
            "name the classes with --categories instead"
        )
    known = set(truth.category_names)
    names = prompted_names(record)
    absent = [n for n in names if n not in known]
    if absent:
        warn(f"prompted classes absent from {truth.source} are not evaluated: {', '.join(absent)}")
    kept = [n for n in names if n in known]
    if not kept:
        raise UsageError(f"none of the prompted classes ({', '.join(names)}) is a category of {truth.source}")
    return kept


def warn(message: str) -> None:
    """One `warning:` line on stderr (also under --quiet / --json: warnings are never silenced)."""
    sys.stderr.write(f"warning: {message}\n")


def _print_tables(report, out: Path | None) -> None:
    from pointglip_data.evaluate.report import stat_labels
    from pointglip_data.evaluate.summary import STAT_NAMES

    console = stdout()
    if not console.is_terminal:
        console.width = max(console.width, 120)  # piped output: keep whole class names and numbers
    rows = [[name, label, _metric(v)] for name, label, v in zip(STAT_NAMES, stat_labels(report.settings), report.stats)]
    title = (
        f"evaluate: {report.num_detections:,} detections on {report.num_images:,} images, "
        f"{report.num_ground_truth:,} ground-truth boxes ({report.seconds:.2f} s)"
    )
    console.print(make_table(title, ["metric", "pycocotools label", "value"], rows))
    s = report.settings
    body = [
        [
            c.name,
            c.num_ground_truth,
            c.num_detections,
            _metric(c.ap),
            _metric(c.ap50),
            _metric(c.ap75),
            _metric(c.ar100),
            c.counts.tp,
            c.counts.fp,
            c.counts.fn,
        ]
        for c in report.categories
    ]
    c = report.counts
    body.append(
        [
            "all",
            report.num_ground_truth,
            report.num_detections,
            _metric(report.stats[0]),
            _metric(report.stats[1]),
            _metric(report.stats[2]),
            _metric(report.stats[8]),
            c.tp,
            c.fp,
            c.fn,
        ]
    )
    console.print(
        make_table(
            f"per class (TP/FP/FN: detections with score >= {s.score_threshold:g} [--score-threshold] "
            f"matching a box at IoU >= {s.count_iou:g} [--count-iou])",
            ["class", "gt", "dets", "AP", "AP50", "AP75", "AR100", "TP", "FP", "FN"],
            body,
        )
    )
    rows = [[f"{s.score_threshold:g} (fixed)", *_count_cells(report.counts)]]
    if report.best_f1 is not None:
        thr = report.best_f1.score_threshold
        rows.append([f"{'none' if thr is None else f'{thr:.4g}'} (maximises F1)", *_count_cells(report.best_f1.counts)])
    console.print(
        make_table(
            f"all classes at IoU >= {s.count_iou:g}: the fixed score threshold and the best single one",
            ["score threshold", "TP", "FP", "FN", "precision", "recall", "F1"],
            rows,
        )
    )
    if report.slices:
        console.print(
            make_table(
                "slices (--slice-by): the statistics on each value's images",
                ["field", "value", "images", "gt", "dets", "AP", "AP50", "AP75", "AR100"],
                [
                    [
                        x.field,
                        x.value,
                        x.num_images,
                        x.num_ground_truth,
                        x.num_detections,
                        *(_metric(x.stats[i]) for i in (0, 1, 2, 8)),
                    ]
                    for x in report.slices
                ],  # fmt: skip
            )
        )
    if report.bootstrap is not None:
        bs = report.bootstrap
        pct = f"{bs.settings.confidence * 100:g}%"
        rows = [[k, _metric(report.summary[k]), _iv(v)] for k, v in bs.metrics.items()]
        rows += [[f"AP {c.name}", _metric(c.ap), _iv(v)] for c, v in zip(report.categories, bs.classes)]
        console.print(
            make_table(
                f"{pct} intervals: bootstrap over images, {bs.settings.replicates:,} replicates, seed {bs.settings.seed}",
                ["metric", "value", f"{pct} interval"],
                rows,
            )
        )
    if report.analysis is not None:
        _print_analysis(console, report.analysis)
    if report.gates:
        console.print(
            make_table(
                "gates (--fail-under)",
                ["gate", "result", "detail"],
                [[r.gate.name, "pass" if r.passed else "FAIL", r.message] for r in report.gates],
            )
        )
    record = report.detect_record
    if record is not None:
        from pointglip_data.evaluate.provenance import describe

        console.print(f"results from: {describe(record)}")
    if out is not None:
        console.print(f"report: {out / 'report.json'}, {out / 'report.md'}")
        console.print(f"next: open {out / 'report.md'} (plots in {out / 'plots'})")


def _print_analysis(console, a) -> None:
    from pointglip_data.evaluate.tide import ERROR_NAMES, MAIN_ERRORS, SPECIAL_ERRORS

    t = a.tide
    rows = [[f"{ERROR_NAMES[k]} ({k})", f"{t.main[k] * 100:.2f}", f"{t.counts[k]:,}"] for k in MAIN_ERRORS]
    rows += [[f"{ERROR_NAMES[k]} ({k})", f"{t.special[k] * 100:.2f}", ""] for k in SPECIAL_ERRORS]
    console.print(
        make_table(
            f"TIDE error types: dAP in AP points (TIDE's AP{t.settings.pos_threshold * 100:g} {t.ap * 100:.2f})",
            ["error type", "dAP", "count"],
            rows,
        )
    )
    im = a.images
    worst = im.worst(min(a.settings.worst_images, 10))
    if worst.size:
        console.print(
            make_table(
                "worst images (missed + false boxes)",
                ["image id", "TP", "FP", "FN"],
                [[int(im.image_ids[i]), int(im.tp[i]), int(im.fp[i]), int(im.fn[i])] for i in worst],
            )
        )


def _iv(v) -> str:
    return "-" if v.low is None else f"[{v.low:.4f}, {v.high:.4f}]"


def _count_cells(c) -> list:
    return [c.tp, c.fp, c.fn, *("-" if v is None else f"{v:.4f}" for v in (c.precision, c.recall, c.f1))]


def _metric(v: float) -> str:
    return "-" if v < 0 else f"{v:.4f}"


def _floats(text: str, option: str) -> tuple[float, ...]:
    try:
        return tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise UsageError(f"{option}: expected a comma list of numbers, got '{text}'") from None


def _ints(text: str, option: str) -> tuple[int, ...]:
    try:
        return tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise UsageError(f"{option}: expected a comma list of integers, got '{text}'") from None
