"""`pointglip evaluate3d`: the nuScenes detection metric (mAP, TP errors, NDS), identical to the devkit's DetectionEval."""

from __future__ import annotations

import sys
from pathlib import Path

import typer

from pointglip_data.cli import options
from pointglip_data.cli.console import make_table, progress_bar, resolve_version, stdout
from pointglip_data.evaluate3d.splits import default_split

HELP = """Score a nuScenes detection results file (3D boxes) on a split of a nuScenes-format dataroot: the nuScenes
detection metric with the detection_cvpr_2019 settings, number for number what nuscenes-devkit's DetectionEval gives
(class ranges, boxes without points and bikes in racks removed, centre-distance matching at 0.5 / 1 / 2 / 4 m, AP,
ATE / ASE / AOE / AVE / AAE at 2 m, NDS).

\b
  --results  the official results file ({meta, results: {sample_token: \\[box]}}), e.g. from `pointglip lift`;
             it must list every sample of the split (an empty list where there are no boxes), nothing else
  --split    an official split (val, mini_val, ...) or a split of DATAROOT/VERSION/splits.json
             (`pointglip synth` writes synth_train and synth_val there)
  --out      a report folder: metrics_summary.json and metrics_details.json (the devkit's files and format),
             report.md, plots/pr_<class>.png, plots/tp_errors.png

With --task tracking: score a nuScenes tracking results file (e.g. from `pointglip track`) the way the devkit's
TrackingEval does (tracking_nips_2019): AMOTA, AMOTP, RECALL, MOTAR, GT, MOTA, MOTP, MT, ML, FAF, TP, FP, FN, IDS,
FRAG, TID, LGD per class and overall; --out writes its metrics_summary.json / metrics_details.json, report.md and
plots/amota.png.

Bad input (a malformed results file, samples outside or missing from the split, an unknown split) stops with one
line naming the file and entry, and writes nothing.
Example: pointglip evaluate3d data -V v1.0-synth --results boxes3d.json --split synth_val --out report3d
         pointglip evaluate3d data -V v1.0-synth --task tracking --results tracks.json --split synth_val
"""
TASKS = ("detection", "tracking")


def register(app: typer.Typer) -> None:
    """Add this stage's command to `app`."""
    app.command("evaluate3d", help=HELP, no_args_is_help=True)(evaluate3d_command)


def evaluate3d_command(
    dataroot: Path = typer.Argument(..., help="nuScenes-format dataroot (holds VERSION/*.json).", show_default=False),
    version: str | None = options.dataset_version(
        "Table folder inside the dataroot, e.g. v1.0-mini, v1.0-trainval, v1.0-synth (default: the only one there)."
    ),
    results: Path = typer.Option(
        ...,
        "--results",
        help="nuScenes detection (or, with --task tracking, tracking) results file.",
        show_default=False,
    ),
    task: str = typer.Option(TASKS[0], "--task", help="detection or tracking (the devkit's TrackingEval)."),
    split: str | None = typer.Option(
        None,
        "--split",
        help="Split to evaluate (default: val for *trainval, mini_val for *mini, else the splits file's *val split or its only one).",
        show_default=False,
    ),
    out: Path | None = typer.Option(
        None, "--out", help="Report folder to write (nothing is written without it).", show_default=False
    ),
    plots: bool = typer.Option(True, "--plots/--no-plots", help="Write the PNG plots into --out."),
    overwrite: bool = options.overwrite("Replace a report already in --out."),
    json_out: bool = options.json_out("Print metrics_summary.json (the devkit's format, NaN included) on stdout."),
    quiet: bool = options.quiet(),
    cache_dir: Path | None = options.cache_dir(),
    no_cache: bool = options.no_cache(),
) -> None:
    from pointglip_data.errors import UsageError
    from pointglip_data.evaluate3d import evaluate3d
    from pointglip_data.evaluate3d.report import check_report_folder, dumps_devkit, write_report

    if task not in TASKS:
        raise UsageError(f"--task {task}: expected one of {', '.join(TASKS)}")
    version = resolve_version(dataroot, version)
    options.use_table_cache(cache_dir, no_cache)
    split = split or default_split(dataroot, version)
    if out is not None:
        check_report_folder(out, overwrite=overwrite)  # before the work, not after it
    show = not (quiet or json_out) and sys.stderr.isatty()
    if task == "tracking":
        _tracking(dataroot, version, results, split, out, plots, overwrite, json_out, quiet, show)
        return
    with progress_bar(show) as progress:
        task = progress.add_task("evaluate3d", total=2 if out is not None else 1)
        ev = evaluate3d(dataroot, version, results, split)
        progress.update(task, advance=1, description="evaluate3d: writing report")
        files = write_report(ev, out, plots=plots, overwrite=overwrite) if out is not None else None
        progress.update(task, advance=1 if out is not None else 0, description="evaluate3d: done")
    if json_out:
        sys.stdout.write(dumps_devkit(ev.summary()) + "\n")
    elif not quiet:
        print_tables(ev, files.summary.parent if files else None)


def _tracking(dataroot, version, results, split, out, plots, overwrite, json_out, quiet, show) -> None:
    from pointglip_data.evaluate3d.config import TRACKING_METRICS
    from pointglip_data.evaluate3d.report import dumps_devkit
    from pointglip_data.evaluate3d.tracking import evaluate_tracking
    from pointglip_data.evaluate3d.tracking_report import fmt, tracking_rows, write_tracking_report

    with progress_bar(show) as progress:
        task = progress.add_task("evaluate3d tracking", total=2 if out is not None else 1)
        ev = evaluate_tracking(dataroot, version, results, split)
        progress.update(task, advance=1, description="evaluate3d: writing report")
        files = write_tracking_report(ev, out, plots=plots, overwrite=overwrite) if out is not None else None
        progress.update(task, advance=1 if out is not None else 0, description="evaluate3d: done")
    if json_out:
        sys.stdout.write(dumps_devkit(ev.summary()) + "\n")
        return
    if quiet:
        return
    console = stdout()
    if not console.is_terminal:
        console.width = max(console.width, 160)
    title = (
        f"evaluate3d tracking: split {ev.split}, {ev.num_samples:,} samples, {ev.num_scenes:,} scenes "
        f"({ev.eval_time:.2f} s); AMOTA {fmt('amota', ev.overall('amota'))}"
    )
    body = [[r[0], *[fmt(m, v) for m, v in zip(TRACKING_METRICS, r[1:])]] for r in tracking_rows(ev)]
    console.print(make_table(title, ["class", *[m.upper() for m in TRACKING_METRICS]], body))
    if files is not None:
        console.print(f"report: {files.summary.parent}")


def print_tables(ev, out: Path | None) -> None:
    from pointglip_data.evaluate3d.config import TP_METRIC_SHORT, TP_METRICS
    from pointglip_data.evaluate3d.report import summary_rows

    console = stdout()
    if not console.is_terminal:
        console.width = max(console.width, 120)
    m = ev.metrics
    title = (
        f"evaluate3d: split {ev.split}, {ev.num_samples:,} samples, {ev.pred_counts.after_bike_racks:,} predictions "
        f"and {ev.gt_counts.after_bike_racks:,} ground-truth boxes after filtering ({m.eval_time:.2f} s)"
    )
    rows = [["mAP", m.mean_ap], *[[f"m{TP_METRIC_SHORT[k]}", v] for k, v in m.tp_errors.items()], ["NDS", m.nd_score]]
    console.print(make_table(title, ["metric", "value"], rows))
    cols = ["class", "GT", "predictions", "AP", *[TP_METRIC_SHORT[k] for k in TP_METRICS]]
    body = [[r[0], r[1], r[2], *[_metric(v) for v in r[3:]]] for r in summary_rows(ev)]
    console.print(make_table("per class (AP: mean over 0.5 / 1 / 2 / 4 m; TP errors at 2 m)", cols, body))
    if ev.open_vocabulary:
        n = sum(ev.open_vocabulary.values())
        console.print(f"{n:,} open-vocabulary boxes ({', '.join(ev.open_vocabulary)}) were validated, not scored")
    if out is not None:
        console.print(f"report: {out}")


def _metric(v: float) -> str:
    return "n/a" if v != v else f"{v:.4f}"
