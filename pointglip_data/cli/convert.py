"""`pointglip convert` and `pointglip preview`."""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

import typer

from pointglip_data.cli import options
from pointglip_data.cli.console import make_table, print_json, progress_bar, resolve_version, stdout
from pointglip_data.convert.config import ConvertConfig
from pointglip_data.convert.pipeline import convert_dataset
from pointglip_data.convert.preview import default_sample, read_conversion_manifest, write_preview
from pointglip_data.errors import Interrupted, OutputError, caused_by_interrupt


def register(app: typer.Typer) -> None:
    app.command("convert")(_resumable(convert))
    app.command("preview")(preview)


def _resumable(command: Callable[..., int]) -> Callable[..., int]:
    """Ctrl-C during `convert`: one line saying so and that a rerun resumes, exit 130 (records already written
    are complete files, see `convert_dataset`); an --out that is an existing file is refused before any work."""

    @functools.wraps(command)
    def run(*args: Any, **kwargs: Any) -> int:
        out = Path(kwargs["out"])
        if out.exists() and not out.is_dir():
            raise OutputError(f"{out}: exists and is not a folder (--out names the output folder)")
        try:
            return command(*args, **kwargs)
        except BaseException as exc:
            if not caused_by_interrupt(exc):
                raise
            raise Interrupted(
                f"convert interrupted; the keyframes finished so far are kept in {out}, "
                "run the same command again to resume"
            ) from None

    return run


def convert(
    dataroot: Path = typer.Argument(..., help="nuScenes-format dataroot (real, or made by `pointglip synth`)."),
    version: str | None = options.dataset_version(),
    old_version: str | None = options.hidden_alias("-v"),
    out: Path = typer.Option(..., "--out", "-o", help="Output folder (depth maps, COCO files, box tensors, manifest)."),
    split: str = typer.Option(
        None,
        "--split",
        help="Comma-separated splits: train, val, test, mini_train, mini_val, all (default: the dataset's own).",
    ),
    min_depth: float = typer.Option(1.0, "--min-depth", help="Drop points nearer than this to a camera, metres."),
    max_points: int = typer.Option(
        50_000, "--max-points", help="Cap on lidar points per keyframe (deterministic subsample)."
    ),
    sweeps: int = typer.Option(1, "--sweeps", help="Aggregate this many sweeps per keyframe (motion-compensated)."),
    interp_points: int = typer.Option(
        5, "--interp-points", help="Points inserted between neighbouring returns of a ring (cubic)."
    ),
    max_gap: float = typer.Option(
        1.0, "--max-gap", help="No interpolation across a range jump larger than this, metres."
    ),
    rings: Literal["auto", "column", "elevation"] = typer.Option(
        "auto", "--rings", help="Ring index: auto, column (5th column), elevation (from angles)."
    ),
    splat: Literal["weighted", "zbuffer"] = typer.Option(
        "weighted", "--splat", help="weighted (mean over the window) or zbuffer (nearest wins)."
    ),
    size_x: int = typer.Option(4, "--size-x", help="Splat window width, pixels."),
    size_y: int = typer.Option(4, "--size-y", help="Splat window height, pixels."),
    image_mode: Literal["inverse", "linear", "turbo", "jet"] = typer.Option(
        "inverse", "--image-mode", help="8-bit rendering: inverse (near is bright), linear, turbo, jet."
    ),
    scale: float = typer.Option(
        1.0, "--scale", help="Output resolution relative to the camera's (0.25 gives 400x225)."
    ),
    format: Literal["png", "sparse", "both"] = typer.Option(
        "png", "--format", help="png (16-bit depth + 8-bit rendering), sparse (points), both."
    ),
    renderings: Literal["png", "none"] = typer.Option(
        "png", "--renderings", help="With the 16-bit PNGs, also write 8-bit renderings (readers can render them)."
    ),
    box_mode: Literal["clip", "devkit"] = typer.Option(
        "clip", "--box-mode", help="clip (near-plane clipped, tight) or devkit (nuScenes/mmdet3d recipe)."
    ),
    min_visibility: float = typer.Option(
        0.2, "--min-visibility", help="Cull 2D boxes less visible than this in the depth map."
    ),
    min_points: int = typer.Option(1, "--min-points", help="Cull 2D boxes with fewer lidar points in that camera."),
    classes: str = typer.Option(
        "raw", "--classes", help="raw (23 categories), detection (10 classes) or a JSON mapping file."
    ),
    max_boxes: int = typer.Option(
        0, "--max-boxes", help="Rows of the padded box tensors (0 = largest count in the data)."
    ),
    camera_images: bool = typer.Option(
        False, "--camera-images", help="Also write the camera images at the output resolution."
    ),
    seed: int = options.seed("Seed of the --max-points subsampling."),
    cameras: str = typer.Option(
        ConvertConfig().cameras,
        "--cameras",
        help="Comma-separated camera channels to convert (default: the dataroot's cameras; nuScenes: the six).",
    ),
    workers: int = options.workers(
        "Keyframes converted in parallel processes (with 1, where it may use two cores, the process writes each "
        "keyframe's files in a second thread while it computes the next).",
        default=1,
    ),
    overwrite: bool = options.overwrite("Start over instead of resuming a previous run in OUT."),
    keep_going: bool = typer.Option(False, "--keep-going", help="Record failing keyframes in the manifest and go on."),
    as_json: bool = options.json_out("Print the manifest summary as JSON."),
    quiet: bool = options.quiet("No progress bar or tables."),
    cache_dir: Path | None = options.cache_dir(),
    no_cache: bool = options.no_cache(),
) -> int:
    """Turn every lidar keyframe into six camera-view depth maps and its 3D boxes into COCO 2D boxes.

    A rerun resumes where an interrupted run stopped and gives the same bytes; --overwrite starts over.
    """
    config = ConvertConfig(
        min_depth=min_depth, max_points=max_points, sweeps=sweeps, interp_points=interp_points, max_gap=max_gap,
        rings=rings, splat=splat, size_x=size_x, size_y=size_y, image_mode=image_mode, scale=scale, format=format,
        box_mode=box_mode, min_visibility=min_visibility, min_points=min_points, classes=classes, max_boxes=max_boxes,
        camera_images=camera_images, seed=seed, renderings=renderings, cameras=cameras,
    )  # fmt: skip
    splits = [s.strip() for s in split.split(",") if s.strip()] if split else None
    version = resolve_version(dataroot, version, old_version)
    options.use_table_cache(cache_dir, no_cache)
    start = time.perf_counter()
    with progress_bar(enabled=not (quiet or as_json)) as progress:
        task = None  # added once the run starts: a refused rerun shows no empty bar

        def on_start(total: int, done: int) -> None:
            nonlocal task
            task = progress.add_task("converting keyframes", total=total, completed=done)

        def on_keyframe(_token: str, _status: str) -> None:
            if task is not None:
                progress.advance(task)

        manifest = convert_dataset(
            dataroot, version, out, config, splits=splits, workers=workers, overwrite=overwrite, keep_going=keep_going,
            on_start=on_start, on_keyframe=on_keyframe,
        )  # fmt: skip
    seconds = time.perf_counter() - start
    failed = [t for t, k in manifest["keyframes"].items() if k["status"] != "done"]
    summary = {
        "out": str(out),
        "seconds": round(seconds, 2),
        "counts": manifest["counts"],
        "culling": manifest["culling"],
        "box_tensors": manifest["box_tensors"],
        "failed_keyframes": failed,
    }
    if as_json:
        print_json(summary)
    elif not quiet:
        con = stdout()
        rows = [(s, c["keyframes"], c["images"], c["annotations"]) for s, c in manifest["counts"].items()]
        con.print(make_table(f"converted to {out} in {seconds:.1f} s", ["split", "keyframes", "images", "boxes"], rows))
        cul = manifest["culling"]
        crow = [("kept", cul["kept"])] + [(f"culled: {k.replace('_', ' ')}", v) for k, v in cul["culled"].items()]
        if cul["score"]:
            sc = cul["score"]
            crow += [
                ("culling precision (synthetic truth)", sc["precision"] or 0.0),
                ("culling recall", sc["recall"] or 0.0),
            ]
        con.print(make_table("2D boxes", ["", "count"], crow))
        if failed:
            con.print(f"[bold red]{len(failed)} keyframe(s) failed[/] (see manifest.json)")
        con.print(
            f"next: pointglip preview {out} --sample {next(iter(manifest['keyframes']), 'TOKEN')} --out preview.png"
        )
    return 1 if failed else 0


def preview(
    out_dir: Path = typer.Argument(..., help="A folder written by `pointglip convert`."),
    sample: str = typer.Option(None, "--sample", "-s", help="Sample token (default: the first converted keyframe)."),
    out: Path = typer.Option(..., "--out", "-o", help="PNG file to write."),
    image_mode: Literal["inverse", "linear", "turbo", "jet"] | None = typer.Option(
        None,
        "--image-mode",
        help="Render depth anew in this mode (default: the conversion's own rendering).",
        show_default=False,
    ),
    camera: bool = typer.Option(True, "--camera/--no-camera", help="Show the camera image beside each depth map."),
    as_json: bool = options.json_out("Print what the picture shows as JSON."),
    quiet: bool = options.quiet("Print nothing but warnings and errors."),
) -> int:
    """Draw one keyframe's six depth maps with their 2D boxes and labels, camera images beside them (boxes drawn
    there too), a title naming the sample and explaining the labels, and a depth colour bar."""
    manifest = read_conversion_manifest(out_dir)
    if sample is None:
        sample = default_sample(manifest)
    info = write_preview(out_dir, sample, out, image_mode=image_mode, with_camera=camera)
    if as_json:
        print_json(info.to_dict())
    elif not quiet:
        con = stdout()
        con.print(
            f"wrote {info.path}: sample {info.sample_token}, {info.boxes} 2D boxes on {len(info.cameras)} cameras"
        )
        train = manifest["files"]["coco"].get("train")
        if train:
            con.print(f"next: pointglip fewshot {out_dir / train} --out splits --count instances --shots 10 --seeds 0")
    return 0
