"""`pointglip fewshot`: K-shot and percentage training splits from a COCO file (TFA, DeFRCN and GLIP protocols)."""

from __future__ import annotations

import sys
from pathlib import Path

import typer

from pointglip_data.cli import options
from pointglip_data.cli.console import make_table, print_json, stderr, stdout
from pointglip_data.errors import UsageError

HELP = """Make few-shot or percentage training splits from a COCO file, the way the field makes them.

\b
  --count instances  TFA / DeFRCN: exactly K boxes per class
                     (--multi-class target-only: TFA, union: DeFRCN)
  --count images     GLIP / ODinW: K images per class, all boxes kept
  --percent 1,2,5    p% of the images, all boxes kept (--stratify)

Writes one COCO file per (protocol, K or p, seed), e.g. instances_10shot_seed3.json, and splits_manifest.json
(boxes per class, classes short of K, unlabeled objects, overshoot, validation overlap) into --out.
Example: pointglip fewshot out/coco_train.json --shots 1,3,10 --seeds 0-2 --val-images 1000 --out splits
"""


def register(app: typer.Typer) -> None:
    """Add this stage's commands to `app`."""
    app.command("fewshot", help=HELP, no_args_is_help=True)(fewshot)


def fewshot(
    coco: Path = typer.Argument(..., help="Source COCO file (e.g. convert's coco_train.json).", show_default=False),
    count: str | None = typer.Option(
        None,
        "--count",
        metavar="[instances|images]",
        help="K-shot protocol: 'instances' (TFA/DeFRCN, default) or 'images' (GLIP/ODinW).",
        show_default=False,
    ),
    percent: str | None = typer.Option(
        None,
        "--percent",
        help="Percentage protocol instead of K-shot: comma list in (0, 100], e.g. 1,2,5.",
        show_default=False,
    ),
    shots: str = typer.Option("1,3,5,10", "--shots", help="K values, comma list (e.g. 1,3,5,10)."),
    seeds: str = typer.Option(
        "0", "--seeds", help="Seeds: list and/or ranges, e.g. 0-9 or 3,30,300 (at most 1,000 values)."
    ),
    multi_class: str | None = typer.Option(
        None,
        "--multi-class",
        metavar="[union|target-only]",
        help="instances only: 'union' (DeFRCN, default: an image taken for several classes carries all their taken "
        "boxes) or 'target-only' (TFA: one image entry per (image, class), other classes left out).",
        show_default=False,
    ),
    nested: bool = typer.Option(
        True, "--nested/--no-nested", help="For one seed, smaller splits lie inside larger ones (TFA)."
    ),
    stratify: bool = typer.Option(
        False, "--stratify", help="percent only: every sampled class keeps at least one image."
    ),
    strict: bool = typer.Option(False, "--strict", help="Fail instead of warning when a class cannot get exactly K."),
    classes: str | None = typer.Option(
        None,
        "--classes",
        help="Sample only these classes (names or ids, comma list); others count as unlabeled.",
        show_default=False,
    ),
    skip_empty_classes: bool = typer.Option(
        False, "--skip-empty-classes", help="Skip (with a warning) sampled classes that have no non-crowd box."
    ),
    group_by: str | None = typer.Option(
        None,
        "--group-by",
        help="Sample images sharing this field's value as one unit, e.g. sample_token (the six cameras of a keyframe).",
        show_default=False,
    ),
    val_images: int | None = typer.Option(
        None,
        "--val-images",
        help="Hold out N images (whole units) as val.json; no split touches them.",
        show_default=False,
    ),
    val_split: Path | None = typer.Option(
        None, "--val-split", help="A COCO file of validation images to keep out of every split.", show_default=False
    ),
    val_key: str = typer.Option(
        "file_name", "--val-key", help="Image field matching --val-split images to the source."
    ),
    val_seed: int = typer.Option(
        0, "--val-seed", help="Seed of the --val-images draw (the same hold-out for every seed)."
    ),
    val_group_by: str | None = typer.Option(
        None,
        "--val-group-by",
        help="Hold out images sharing this field's value together (default: --group-by), e.g. sample_token, "
        "while the splits still sample single images.",
        show_default=False,
    ),
    out: Path = typer.Option(Path("splits"), "--out", help="Output folder."),
    overwrite: bool = options.overwrite("Replace existing outputs in --out."),
    json_out: bool = options.json_out("Print the manifest as JSON on stdout (no table)."),
    quiet: bool = options.quiet("Print nothing but warnings and errors."),
) -> None:
    from pointglip_data.fewshot.config import FewshotConfig, parse_int_list, parse_percent_list
    from pointglip_data.fewshot.output import write_splits
    from pointglip_data.fewshot.splits import make_splits

    if percent is not None and count is not None:
        raise UsageError("--count and --percent are two protocols; pass one of them")
    if count is not None and count not in ("instances", "images"):
        raise UsageError(f"--count must be 'instances' or 'images', got '{count}'")
    protocol = "percent" if percent is not None else (count or "instances")
    if multi_class is not None and protocol != "instances":
        raise UsageError("--multi-class applies to --count instances only")
    if stratify and protocol != "percent":
        raise UsageError("--stratify applies to --percent splits only")
    config = FewshotConfig(
        protocol=protocol,
        shots=parse_int_list(shots, "--shots") if protocol != "percent" else (),
        percents=parse_percent_list(percent) if percent is not None else (),
        seeds=parse_int_list(seeds, "--seeds"),
        nested=nested,
        multi_class=multi_class or "union",
        classes=tuple(c for c in classes.split(",")) if classes is not None else None,
        stratify=stratify,
        strict=strict,
        group_by=group_by,
        val_images=val_images,
        val_split=val_split,
        val_key=val_key,
        val_seed=val_seed,
        val_group_by=val_group_by,
        skip_empty_classes=skip_empty_classes,
    )
    show_progress = not (quiet or json_out) and sys.stderr.isatty()
    if show_progress:
        with stderr().status(f"sampling {protocol} splits from {coco.name}"):
            result = make_splits(coco, config)
    else:
        result = make_splits(coco, config)
    manifest = write_splits(result, out, overwrite=overwrite)
    if json_out:
        print_json(manifest)
    elif not quiet:
        _print_summary(manifest, out)
        _print_next(manifest, out, coco)


def _print_summary(manifest: dict, out: Path) -> None:
    console = stdout()
    splits = manifest["splits"]
    protocol = manifest["config"]["protocol"]
    is_images = protocol == "images"
    columns = ["split", "images", "boxes", "crowd"] + (["short of K"] if protocol != "percent" else [])
    columns += ["unlabeled"] + (["overshoot"] if is_images else [])
    if manifest["validation"]:
        columns.append("val overlap")
    rows = []
    for s in splits:
        row = [s["name"], s["entries"], s["boxes"], s["crowd"]]
        if protocol != "percent":
            row.append(", ".join(s["classes_short"]) or "-")
        row.append(s["unlabeled_objects"])
        if is_images:
            row.append(s["overshoot"])
        if manifest["validation"]:
            ov = s["validation_overlap"]
            row.append(ov["images"] + (ov["groups"] or 0))
        rows.append(row)
    src = manifest["source"]
    console.print(
        _wide_first_column(
            make_table(f"fewshot: {len(splits)} splits from {src['file']} -> {out}", columns, rows), rows
        )
    )
    first_seed = manifest["config"]["seeds"][0]
    per_class = [s for s in splits if s["seed"] == first_seed]
    if per_class:
        cols = ["class"] + [s["name"].replace(f"_seed{first_seed}", "") for s in per_class]
        body = []
        for i, cat in enumerate(per_class[0]["classes"]):
            cells = []
            for s in per_class:
                c = s["classes"][i]
                cell = f"{c['boxes']}"
                if c["unlabeled"]:
                    cell += f" (+{c['unlabeled']} unlab.)"
                if c["overshoot"]:
                    cell += f" [{c['overshoot']} over K]"
                cells.append(cell if c["sampled"] or c["boxes"] or c["unlabeled"] else "-")
            body.append([cat["name"], *cells])
        console.print(
            _wide_first_column(
                make_table(f"boxes per class, seed {first_seed} (+ unlabeled objects)", cols, body), body
            )
        )
    if manifest["validation"]:
        v = manifest["validation"]
        held = v.get("images") if v["mode"] == "sampled" else v.get("excluded_images")
        shared = sum(
            (s["validation_overlap"]["images"] or 0) + (s["validation_overlap"]["groups"] or 0) for s in splits
        )
        console.print(
            f"validation ({v['mode']}, {v['file']}): {held} images held out; shared with the splits: {shared}"
        )
    console.print(f"manifest: {out / 'splits_manifest.json'}")


def _print_next(manifest: dict, out: Path, coco: Path) -> None:
    val = coco.with_name("coco_val.json")
    first = manifest["splits"][0]["file"] if manifest["splits"] else "SPLIT.json"
    stdout().print(
        f"next: pointglip train --train {out / first} --val {val if val.is_file() else 'VAL.json'} "
        f"--images {coco.parent} --out run"
    )


def _wide_first_column(table, rows):
    # Split names are what a user copies into `train --train`; never truncate them.
    table.columns[0].no_wrap = True
    table.columns[0].min_width = max((len(str(r[0])) for r in rows), default=5)
    return table
