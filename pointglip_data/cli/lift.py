"""`pointglip lift`: 2D detections on convert's depth maps -> 3D boxes in the nuScenes detection results format."""

from __future__ import annotations

import sys
from pathlib import Path

import typer

from pointglip_data.cli import options
from pointglip_data.cli.console import make_table, print_json, progress_bar, resolve_version, stdout

HELP = """Lift 2D detections to oriented 3D boxes with the keyframe's lidar points, and write the official nuScenes
detection results file (it loads in the devkit's load_prediction unchanged; `pointglip evaluate3d` scores it).

Per detection: the points (convert's sweeps and point cap) that project inside the box, minus a RANSAC ground plane; Euclidean clustering (voxel connected components); the cluster that best covers the box (the nearest on ties); an L-shape rectangle in bird's-eye view; sizes blended with the class prior, the centre pushed back from the sensor; a cross-camera merge; velocity from an earlier sweep. Score = 2D score x geometric quality (see docs/lift.md).

\b
  --convert      the output folder of `pointglip convert` (its manifest says how the
                 depth maps were made)
  --detections   COCO results on that folder's images: \\[{image_id, category_id, bbox, score}]
  --size-priors  JSON {"class": \\[w, l, h]} (or a COCO file with box3d); default: a
                 training split's box3d sizes

Example: pointglip lift data --version v1.0-synth --convert conv --detections dets.json --out boxes3d.json
"""


def register(app: typer.Typer) -> None:
    """Add this stage's commands to `app`."""
    app.command("lift", help=HELP, no_args_is_help=True)(lift_command)


def lift_command(
    dataroot: Path = typer.Argument(..., help="nuScenes-format dataroot the convert folder was made from."),
    version: str | None = options.dataset_version(),
    old_version: str | None = options.hidden_alias("-v"),
    convert: Path = typer.Option(..., "--convert", help="Output folder of `pointglip convert`.", show_default=False),
    detections: Path = typer.Option(
        ..., "--detections", help="COCO detections on the convert folder's images.", show_default=False
    ),
    out: Path = typer.Option(..., "--out", "-o", help="Results file to write (boxes3d.json).", show_default=False),
    size_priors: Path | None = typer.Option(
        None, "--size-priors", help="JSON of class -> [w, l, h] metres (or a COCO file with box3d).", show_default=False
    ),
    split: str | None = typer.Option(
        None,
        "--split",
        help="Split of the convert folder to cover (default: the detections' split).",
        show_default=False,
    ),
    method: str = typer.Option(
        "cluster",
        "--method",
        metavar="[cluster|baseline]",
        help="cluster (the method) or baseline (median depth + prior).",
    ),
    ground: bool = typer.Option(True, "--ground/--no-ground", help="Remove a RANSAC ground plane per keyframe."),
    cluster: bool = typer.Option(True, "--cluster/--no-cluster", help="Cluster each frustum (off: all its points)."),
    priors: bool = typer.Option(True, "--priors/--no-priors", help="Blend sizes with the class priors."),
    merge: bool = typer.Option(True, "--merge/--no-merge", help="Merge one object's boxes from two cameras."),
    velocity: bool = typer.Option(True, "--velocity/--no-velocity", help="Velocity from an earlier sweep."),
    fit: str = typer.Option(
        "closeness", "--fit", metavar="[closeness|area]", help="Bird's-eye rectangle fit: closeness (L-shape) or area."
    ),
    max_boxes: int = typer.Option(500, "--max-boxes", help="Boxes per sample (the devkit allows 500)."),
    seed: int = options.seed("Seed of the RANSAC triples."),
    workers: int = options.workers("Keyframes lifted in parallel processes."),
    overwrite: bool = options.overwrite("Replace an existing results file."),
    as_json: bool = options.json_out("Print the summary as JSON."),
    quiet: bool = options.quiet("No progress bar or tables."),
    cache_dir: Path | None = options.cache_dir(),
    no_cache: bool = options.no_cache(),
) -> int:
    from pointglip_data.lift import LiftConfig, lift_dataset

    version = resolve_version(dataroot, version, old_version)
    options.use_table_cache(cache_dir, no_cache)
    config = LiftConfig(
        method=method,
        ground_removal=ground,
        clustering=cluster,
        size_priors=priors,
        merge=merge,
        velocity=velocity,
        fit_criterion=fit,
        max_boxes=max_boxes,
        seed=seed,
    )
    show = not (quiet or as_json) and sys.stderr.isatty()
    with progress_bar(show) as progress:
        task = progress.add_task("lift", total=None)
        summary = lift_dataset(
            dataroot,
            version,
            convert,
            detections,
            out,
            config,
            size_priors=size_priors,
            split=split,
            workers=workers,
            overwrite=overwrite,
            on_start=lambda n: progress.update(task, total=n),
            on_keyframe=lambda _t: progress.advance(task),
        )
    if as_json:
        print_json(summary)
    elif not quiet:
        _print_summary(summary)
    return 0


def _print_summary(s: dict) -> None:
    console = stdout()
    rows = [
        ["keyframes", s["keyframes"]],
        ["detections", s["detections"]],
        ["boxes written (10 classes)", s["boxes"]],
        ["boxes written (open vocabulary)", s["open_vocabulary_boxes"]],
        ["from the prior alone (no lidar point)", s["from_prior"]],
        ["no box (no point, no prior)", s["no_box"]],
        ["merged across cameras", s["merged"]],
        ["dropped by the per-sample cap", s["capped"]],
        ["seconds", round(s["seconds"], 2)],
    ]
    console.print(make_table(f"lift: split {', '.join(s['splits'])} -> {s['output']}", ["", "count"], rows))
    console.print(make_table("boxes per class", ["class", "boxes"], sorted(s["per_class"].items())))
    console.print(f"size priors: {s['size_priors']['source']}")


def demo_table3d(scores3d) -> list:
    """The demo's 3D result as rich renderables: mAP, NDS and the TP errors, AP per class, the report's path."""
    from pointglip_data.evaluate3d.config import TP_METRIC_SHORT

    e = scores3d.tp_errors
    head = make_table(
        f"demo 3D: detector val boxes lifted ({scores3d.boxes} boxes), nuScenes detection metric",
        ["mAP", "NDS", *(TP_METRIC_SHORT[k] for k in e)],
        [[f"{scores3d.mean_ap:.4f}", f"{scores3d.nds:.4f}", *(f"{v:.4f}" for v in e.values())]],
    )
    per_class = make_table(
        "detector 3D per class (val; AP: mean over 0.5 / 1 / 2 / 4 m)",
        ["class", "gt", "AP"],
        [[c, scores3d.gt_per_class.get(c, 0), f"{ap:.4f}"] for c, ap in scores3d.per_class_ap.items()],
    )
    return [head, per_class, f"report3d: {scores3d.report}"]
