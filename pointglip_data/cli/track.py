"""`pointglip track`: 3D multi-object tracking of a detection results file into the nuScenes tracking results file."""

from __future__ import annotations

from pathlib import Path

import typer

from pointglip_data.cli import options
from pointglip_data.cli.console import make_table, resolve_version, stdout
from pointglip_data.track.settings import DEFAULT_TRACK_SETTINGS as D

HELP = """Track the 3D boxes of a nuScenes detection results file over each scene's keyframes: a greedy
closest-distance tracker in the global frame (CenterPoint-style: each track's centre predicted with its velocity,
detections and tracks of the same class paired by ascending centre distance under a per-class gate, tracks dying
after --max-age keyframes without a detection). Writes the official nuScenes tracking results file (meta, results
with tracking_id, tracking_name, tracking_score), which `pointglip evaluate3d --task tracking` and the devkit's
TrackingEval score.

\b
  --detections  a detection results file (e.g. from `pointglip lift`); boxes of the 7 tracking classes are tracked
  --split       track (and check) every sample of this split (default: the samples of the file)
  --write-detections  also write a detection results file whose tracked boxes take their velocity (smoothed
                centred differences along the track), score (blended with the track's mean) and, when moving,
                heading from the track; `pointglip evaluate3d` scores it
Example: pointglip track data -V v1.0-synth --detections boxes3d.json --split synth_val --out tracks.json
"""


def register(app: typer.Typer) -> None:
    """Add this stage's command to `app`."""
    app.command("track", help=HELP, no_args_is_help=True)(track_command)


def track_command(
    dataroot: Path = typer.Argument(..., help="nuScenes-format dataroot (holds VERSION/*.json).", show_default=False),
    version: str | None = options.dataset_version(),
    detections: Path = typer.Option(..., "--detections", help="nuScenes detection results file.", show_default=False),
    out: Path = typer.Option(..., "--out", help="Tracking results file to write (tracks.json).", show_default=False),
    split: str | None = typer.Option(None, "--split", help="Split whose samples to track.", show_default=False),
    max_age: int = typer.Option(D.max_age, "--max-age", help="Keyframes a track survives without a detection."),
    min_hits: int = typer.Option(D.min_hits, "--min-hits", help="Detections a track needs before it is written."),
    min_score: float = typer.Option(D.min_score, "--min-score", help="Ignore detections below this score."),
    write_detections: Path | None = typer.Option(
        None,
        "--write-detections",
        help="Also write the detections refined by their tracks (velocity, score, heading) to this results file.",
        show_default=False,
    ),
    overwrite: bool = options.overwrite("Replace an existing --out file."),
    json_out: bool = options.json_out("Print the run summary as JSON on stdout."),
    quiet: bool = options.quiet(),
) -> None:
    import dataclasses
    import json

    from pointglip_data.track import track_dataset

    version = resolve_version(dataroot, version)
    settings = dataclasses.replace(D, max_age=max_age, min_hits=min_hits, min_score=min_score)
    run = track_dataset(
        dataroot,
        version,
        detections,
        out,
        split=split,
        settings=settings,
        overwrite=overwrite,
        write_detections=write_detections,
    )
    if json_out:
        typer.echo(json.dumps(dataclasses.asdict(run)))
    elif not quiet:
        per_kf = 1000 * run.track_seconds / max(run.samples, 1)
        rows = [
            ["samples", run.samples],
            ["scenes", run.scenes],
            ["detections (tracking classes)", run.detections],
            ["boxes written", run.boxes],
            ["tracks", run.tracks],
            ["tracker CPU ms / keyframe", f"{per_kf:.3f}"],
        ]
        stdout().print(make_table(f"track: {run.output}", ["", "value"], rows))


def demo_table_tracking(scores) -> list:
    """The demo's tracking result: the lifted val boxes tracked, AMOTA / AMOTP / MOTA / IDS, the report's path."""
    head = make_table(
        f"demo tracking: lifted val boxes tracked ({scores.boxes} boxes, {scores.tracks} tracks), nuScenes tracking metric",
        ["AMOTA", "AMOTP", "MOTA", "IDS"],
        [[_f(scores.amota), _f(scores.amotp), _f(scores.mota), "n/a" if scores.ids != scores.ids else int(scores.ids)]],
    )
    return [head, f"report_tracking: {scores.report}"]


def _f(v: float) -> str:
    return "n/a" if v != v else f"{v:.3f}"
