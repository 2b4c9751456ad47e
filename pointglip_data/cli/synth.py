"""`pointglip synth`: write the embedded synthetic dataset in the official nuScenes layout."""

from __future__ import annotations

import time
from pathlib import Path

import typer

from pointglip_data.cli import options
from pointglip_data.cli.console import make_table, print_json, progress_bar, stdout
from pointglip_data.synth import DEFAULT_VERSION, SynthConfig, generate


def register(app: typer.Typer) -> None:
    app.command("synth")(synth)


def synth(
    out: Path = typer.Option(..., "--out", "-o", help="Dataroot to create (tables go to OUT/VERSION/)."),
    scenes: int = typer.Option(2, "--scenes", help="Number of scenes (each with its own road, traffic and log)."),
    samples_per_scene: int = typer.Option(10, "--samples-per-scene", help="Keyframes per scene (2 Hz)."),
    seed: int = options.seed("Random seed; the same arguments give byte-identical files."),
    objects: int = typer.Option(60, "--objects", help="Annotated objects placed per scene (before visibility)."),
    sweeps: bool = typer.Option(
        True, "--sweeps/--no-sweeps", help="Also write the 20 Hz lidar sweeps between keyframes."
    ),
    camera_images: bool = typer.Option(True, "--camera-images/--no-camera-images", help="Render the six camera JPEGs."),
    val_scenes: int = typer.Option(
        None, "--val-scenes", help="Scenes put in the val split (default: 1 in 5, at least 1)."
    ),
    version: str = typer.Option(DEFAULT_VERSION, "--version", "-V", help="Name of the table folder."),
    old_version: str | None = options.hidden_alias("-v"),
    workers: int = options.workers("Scenes simulated in parallel processes.", default=1),
    overwrite: bool = options.overwrite("Replace a dataset already in OUT."),
    as_json: bool = options.json_out("Print the summary as JSON."),
    quiet: bool = options.quiet("No progress bar or table."),
) -> int:
    """Generate a synthetic nuScenes-format dataset: 32-beam lidar sweeps, six camera images, 3D boxes of all 23
    categories, real nuScenes calibration. The official nuscenes-devkit loads it unchanged."""
    if old_version is not None:  # -v: the old spelling (info and convert take --version / -V too)
        typer.echo("warning: -v for the table folder is deprecated, use --version or -V", err=True)
        version = old_version
    config = SynthConfig(
        scenes=scenes,
        samples_per_scene=samples_per_scene,
        seed=seed,
        version=version,
        objects_per_scene=objects,
        sweeps=sweeps,
        camera_images=camera_images,
        val_scenes=val_scenes,
    )
    config.validate()  # before the progress bar: a refusal is one line
    start = time.perf_counter()
    with progress_bar(enabled=not (quiet or as_json)) as progress:
        task = progress.add_task("simulating scenes", total=scenes)
        summary = generate(
            config, out, workers=workers, overwrite=overwrite, on_scene=lambda _i: progress.advance(task)
        )
    summary["seconds"] = round(time.perf_counter() - start, 2)
    if as_json:
        print_json(summary)
    elif not quiet:
        con = stdout()
        con.print(
            make_table(
                f"synthetic dataset written to {out} ({summary['seconds']} s)",
                ["", "count"],
                [
                    (k, summary[k])
                    for k in ("scenes", "keyframes", "lidar_sweeps", "camera_images", "annotations", "instances")
                ],
            )
        )
        con.print(make_table("annotations per category", ["category", "boxes"], summary["categories"].items()))
        con.print(f"next: pointglip info {out}")
    return 0
