"""`pointglip import av2|kitti SRC --out DATAROOT`: another dataset's lidar and boxes as a nuScenes-format dataroot."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import typer

from pointglip_data.cli import options
from pointglip_data.cli.console import make_table, print_json, stdout
from pointglip_data.importers import ImportSettings, import_av2, import_kitti

_DEFAULTS = ImportSettings()


def register(app: typer.Typer) -> None:
    group = typer.Typer(
        help="Import Argoverse 2 or KITTI lidar and 3D boxes as a nuScenes-format dataroot (exit 3: a bad source, "
        "5: an output that exists or cannot be written).",
        no_args_is_help=True,
    )
    group.command("av2")(av2)
    group.command("kitti")(kitti)
    app.add_typer(group, name="import")


def _unknown_option() -> Any:
    return typer.Option(
        _DEFAULTS.unknown_category,
        "--unknown-category",
        help="Map source classes outside the category map to this nuScenes category name (default: an error).",
    )


def _run(
    fn: Callable[..., dict[str, Any]], src: Path, out: Path, settings: ImportSettings, as_json: bool, quiet: bool
) -> int:
    summary = fn(src, out, settings)
    if as_json:
        print_json(summary)
    elif not quiet:
        con = stdout()
        rows = [(k, summary[k]) for k in ("scenes", "keyframes", "annotations", "instances")]
        rows.append(("cameras", ", ".join(summary["cameras"])))
        con.print(make_table(f"{summary['version']} written to {out}", ["", "count"], rows))
        con.print(make_table("annotations per category", ["category", "boxes"], summary["categories"].items()))
        con.print(f"next: pointglip info {out} --version {summary['version']}")
    return 0


def av2(
    src: Path = typer.Argument(..., help="Argoverse 2 sensor data: the dataset root, sensor/, a split or one log."),
    out: Path = typer.Option(..., "--out", "-o", help="Dataroot to create (tables go to OUT/v1.0-av2/)."),
    overwrite: bool = options.overwrite("Replace an existing OUT."),
    unknown_category: str | None = _unknown_option(),
    as_json: bool = options.json_out("Print the summary as JSON."),
    quiet: bool = options.quiet("Print nothing but warnings and errors."),
) -> int:
    """Import Argoverse 2 sensor logs: each sweep a keyframe, its cuboids, the 9 cameras' calibration."""
    settings = ImportSettings(unknown_category=unknown_category, overwrite=overwrite)
    return _run(import_av2, src, out, settings, as_json, quiet)


def kitti(
    src: Path = typer.Argument(..., help="KITTI object benchmark: the folder holding training/ (or training/ itself)."),
    out: Path = typer.Option(..., "--out", "-o", help="Dataroot to create (tables go to OUT/v1.0-kitti/)."),
    overwrite: bool = options.overwrite("Replace an existing OUT."),
    unknown_category: str | None = _unknown_option(),
    as_json: bool = options.json_out("Print the summary as JSON."),
    quiet: bool = options.quiet("Print nothing but warnings and errors."),
) -> int:
    """Import KITTI frames: velodyne sweep, label_2 boxes, image_2's camera (one scene per frame)."""
    settings = ImportSettings(unknown_category=unknown_category, overwrite=overwrite)
    return _run(import_kitti, src, out, settings, as_json, quiet)
