"""`pointglip info`: what a nuScenes-format dataroot holds, and any problems found in it."""

from __future__ import annotations

from pathlib import Path

import typer

from pointglip_data.cli import options
from pointglip_data.cli.console import make_table, print_json, resolve_version, stdout
from pointglip_data.nuscenes.reader import open_dataset
from pointglip_data.nuscenes.validate import check_keyframe_files, check_keyframe_sensors


def register(app: typer.Typer) -> None:
    app.command("info")(info)


def info(
    dataroot: Path = typer.Argument(..., help="nuScenes-format dataroot (holds VERSION/*.json, samples/, sweeps/)."),
    version: str | None = options.dataset_version(),
    old_version: str | None = options.hidden_alias("-v"),
    check_files: bool = typer.Option(
        True,
        "--check-files/--no-check-files",
        help="Check that keyframe lidar and camera files exist (and lidar sizes).",
    ),
    deep: bool = typer.Option(
        False,
        "--deep",
        help="Also read the points of every lidar file, keyframes and the sweeps between them, and report "
        "unreadable or non-finite ones (a bad sweep is a warning: only convert --sweeps > 1 reads sweeps).",
    ),
    as_json: bool = options.json_out("Print the summary as JSON."),
    quiet: bool = options.quiet("Print only problems."),
    cache_dir: Path | None = options.cache_dir(),
    no_cache: bool = options.no_cache(),
) -> int:
    """Summarise a dataroot: scenes, keyframes, sweeps, annotations per category, sensors, and problems.

    Exits 0 when the tables are usable, 3 when a problem makes them unusable (each printed on one line).
    """
    version = resolve_version(dataroot, version, old_version)
    options.use_table_cache(cache_dir, no_cache)
    reader = open_dataset(dataroot, version, strict=False)
    summary = reader.summary()
    summary["cache"] = reader.cache.as_dict()
    # everything convert would stop on: missing keyframe sensors, then the files (their points with --deep)
    found = check_keyframe_sensors(
        reader.tables, channel=reader.sample_data_channel, sample_rows=reader.sample_data_sample
    )
    if check_files or deep:
        found += check_keyframe_files(reader.dataroot, reader.tables, deep=deep)
    summary["problems"] += [{"level": p.level, "message": p.message} for p in found]
    errors = [p for p in summary["problems"] if p["level"] == "error"]
    # problems go to stderr, one line each, so scripts can grep them and `--json` stays parseable
    for p in summary["problems"]:
        typer.echo(f"{p['level']}: {p['message']}", err=True)
    if as_json:
        print_json(summary)
    elif not quiet:
        con = stdout()
        con.print(f"[bold]{summary['dataroot']}[/] version [bold]{summary['version']}[/]")
        con.print(
            make_table(
                None,
                ["", "count"],
                [
                    ("scenes", summary["scenes"]),
                    ("keyframes (samples)", summary["keyframes"]),
                    ("lidar sweeps (all)", summary["lidar_sweeps"]),
                    ("sample_data rows", summary["sample_data"]),
                    ("annotations", summary["annotations"]),
                    ("instances", summary["instances"]),
                ],
            )
        )
        con.print(make_table("annotations per category", ["category", "boxes"], sorted(summary["categories"].items())))
        con.print(
            make_table(
                "sensors",
                ["channel", "modality", "sample_data", "keyframes"],
                [(ch, s["modality"], s["sample_data"], s["keyframes"]) for ch, s in sorted(summary["sensors"].items())],
            )
        )
        con.print(_cache_line(summary["cache"]))
        n_warn = len(summary["problems"]) - len(errors)
        con.print(
            f"{len(errors)} error(s), {n_warn} warning(s)" + (" (listed on stderr)" if summary["problems"] else "")
        )
        if not errors:
            con.print(f"next: pointglip convert {dataroot} --version {version} --out conv --scale 0.25")
    return 3 if errors else 0


def _cache_line(cache: dict) -> str:
    """'table cache: hit, 1.2 MB in PATH' (or off / unavailable)."""
    if cache["path"] is None:
        return f"table cache: {cache['state']} ({cache['reason']})"
    return f"table cache: {cache['state']}, {cache['bytes'] / 1e6:.1f} MB in {cache['path']}"
