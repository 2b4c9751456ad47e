"""`pointglip train`, `pointglip detect` and `pointglip demo`: the grounding detector from the command line."""

from __future__ import annotations

import sys
from pathlib import Path

import typer

from pointglip_data.cli import options
from pointglip_data.cli.console import make_table, print_json, progress_bar, stderr, stdout
from pointglip_data.errors import UsageError

TRAIN_HELP = """Train the built-in grounding detector on a COCO split (e.g. a fewshot split of convert's output).

GLIP's design at CPU scale: a small CNN + FPN over the depth rendering, the prompt encoded by the pretrained all-MiniLM-L6-v2 (frozen), bidirectional image-text fusion, and region-word alignment scores trained with a token-level focal loss, GIoU and centerness. Early stopping on validation AP50 after --patience epochs without improvement (the paper's 8).

Writes into --out: best.pt and last.pt (checkpoints with their config), metrics.json (one record per epoch), config.json. --resume continues an interrupted run exactly; the same --seed and --threads give the same weights.

Example: pointglip train --train splits/instances_10shot_seed0.json --val out/coco_val.json --images out --out run
"""

DETECT_HELP = """Detect the classes a prompt names on the images of a COCO file; write standard COCO results.

--prompt "car. truck. traffic cone" (GLIP's '. ') or "car, truck" (the paper's ', '); default: the checkpoint's classes (builtin) or the COCO file's categories. A name absent from the COCO file gets a new category id (and category_name in its results).

Backends: builtin (--checkpoint from `pointglip train`); hf-grounding-dino and hf-owlv2 (--weights DIR: a Hugging Face model folder on disk, loaded offline; GPU when present); baselines random-boxes and depth-blob (a non-learned detector of above-ground blobs in the depth map).

Example: pointglip detect --checkpoint run/best.pt --images out/coco_val.json --out dets.json
"""

DEMO_HELP = """Run the whole pipeline on a fresh synthetic dataset and print the evaluation table.

synth -> convert (--scale 0.25) -> fewshot (10-shot, instances) -> train -> detect (and both baselines) -> evaluate -> report, in a few minutes on CPU. Everything stays in --out: data/, converted/, splits/, run/, dets.json, baselines/, report/, demo.json. --tiny runs a minimal version (about a minute), as CI does.
"""


def register(app: typer.Typer) -> None:
    """Add `train`, `detect` and `demo` to `app`."""
    app.command("train", help=TRAIN_HELP, no_args_is_help=True)(train)
    app.command("detect", help=DETECT_HELP, no_args_is_help=True)(detect)
    app.command("demo", help=DEMO_HELP)(demo)


def _show_progress(quiet: bool, json_out: bool) -> bool:
    return not (quiet or json_out) and sys.stderr.isatty()


def train(
    train_json: Path = typer.Option(..., "--train", help="COCO training split.", show_default=False),
    val_json: Path = typer.Option(
        ..., "--val", help="COCO validation file (early stopping on its AP50).", show_default=False
    ),
    images: Path | None = typer.Option(
        None,
        "--images",
        help="Folder the images' file names are relative to "
        "(convert's output folder); default: the --train file's folder.",
        show_default=False,
    ),
    out: Path = typer.Option(..., "--out", help="Run folder for checkpoints and metrics.", show_default=False),
    epochs: int = typer.Option(60, "--epochs", help="Maximum epochs."),
    patience: int = typer.Option(8, "--patience", help="Stop after this many epochs without a better val AP50."),
    batch: int = typer.Option(8, "--batch", help="Images per step."),
    lr: float = typer.Option(2e-3, "--lr", help="AdamW learning rate (warmup, then cosine decay)."),
    seed: int = options.seed("Seed of weights, data order and augmentation."),
    image_size: int = typer.Option(320, "--image-size", help="Long side of the network input in pixels."),
    image_field: str = typer.Option(
        "file_name",
        "--image-field",
        help="Image field to train on: file_name (depth) or camera_file_name (camera "
        "images; validation stays on depth: the paper's transfer setting).",
    ),
    input_encoding: str = typer.Option(
        "auto",
        "--input",
        help="rendering (the 8-bit depth image, as the paper), "
        "hha (rendering, height above the road, gap-closed inverse depth; needs "
        "convert's depth_file and cam_intrinsic), or auto (hha where possible).",
    ),
    text_encoder: str = typer.Option(
        "minilm", "--text-encoder", help="minilm (pretrained, open vocabulary) or class-embedding (closed set)."
    ),
    separator: str = typer.Option(". ", "--separator", help="Prompt separator: '. ' (GLIP) or ', ' (the paper)."),
    fusion_layers: int = typer.Option(1, "--fusion-layers", help="Bidirectional fusion layers (0 disables fusion)."),
    backbone: str = typer.Option("small", "--backbone", help="small (from scratch) or resnet18 (torchvision layout)."),
    backbone_weights: Path | None = typer.Option(
        None,
        "--backbone-weights",
        help="A torchvision-format resnet18 state dict on disk to start from.",
        show_default=False,
    ),
    val_max_images: int = typer.Option(
        150, "--val-max-images", help="Score this many (seeded) val images per epoch; 0 = all."
    ),
    min_epochs: int = typer.Option(0, "--min-epochs", help="Never stop early before this epoch."),
    threads: int = typer.Option(
        0, "--threads", help="Torch threads; 0 = all cores (1 is faster when other processes share the cores)."
    ),
    resume: bool = typer.Option(False, "--resume", help="Continue the run in --out from last.pt."),
    overwrite: bool = options.overwrite("Replace a run already in --out."),
    json_out: bool = options.json_out("Print the result as JSON on stdout."),
    quiet: bool = options.quiet(),
) -> None:
    from pointglip_data.detector.config import ModelConfig, TrainConfig

    if resume and overwrite:
        raise UsageError("--resume and --overwrite exclude each other")
    cfg = TrainConfig(
        model=ModelConfig(
            image_max_side=image_size,
            input_encoding=input_encoding,
            text_encoder=text_encoder,
            prompt_separator=separator,
            fusion_layers=fusion_layers,
            backbone=backbone,
        ),
        epochs=epochs,
        patience=patience,
        batch_size=batch,
        lr=lr,
        seed=seed,
        image_field=image_field,
        val_max_images=val_max_images,
        min_epochs=min_epochs,
        threads=threads,
    ).validate()
    result = run_training(
        cfg,
        train_json,
        val_json,
        images if images is not None else train_json.parent,
        out,
        backbone_weights=str(backbone_weights) if backbone_weights else None,
        resume=resume,
        overwrite=overwrite,
        show_progress=_show_progress(quiet, json_out),
        quiet=quiet or json_out,
    )
    summary = {
        "out": str(out),
        "best_epoch": result.best_epoch,
        "best_val_ap50": result.best_ap50,
        "epochs_run": result.epochs_run,
        "stopped": result.stopped,
        "seconds": round(result.seconds, 1),
    }
    if json_out:
        print_json(summary)
    elif not quiet:
        rows = [[k, f"{v:.1f} s" if k == "seconds" else v] for k, v in summary.items()]
        stdout().print(make_table(f"train: {train_json.name} -> {out}", ["", "value"], rows))
        stdout().print(f"next: pointglip detect --checkpoint {out / 'best.pt'} --images {val_json} --out dets.json")


def run_training(
    cfg,
    train_json,
    val_json,
    images,
    out,
    *,
    backbone_weights=None,
    resume=False,
    overwrite=False,
    show_progress=False,
    quiet=False,
    val_images_root=None,
):  # noqa: ANN001
    """The library's `detector.train.train`, with a progress bar (loss, validation AP50, ETA) or a line per epoch."""
    from pointglip_data.detector.train import train as train_detector

    with progress_bar(show_progress) as progress:
        on_step, on_epoch = training_callbacks(progress, cfg.epochs, show_progress=show_progress, quiet=quiet)
        return train_detector(
            cfg,
            train_json,
            val_json,
            images,
            out,
            val_images_root=val_images_root,
            backbone_weights=backbone_weights,
            resume=resume,
            overwrite=overwrite,
            on_step=on_step,
            on_epoch=on_epoch,
        )


def training_callbacks(progress, epochs: int, *, show_progress: bool, quiet: bool):  # noqa: ANN001, ANN201
    """`(on_step, on_epoch)` for `detector.train.train` that drive `progress` (a rich Progress) or, without a bar,
    print one line per epoch on stderr (nothing when `quiet`)."""
    task = progress.add_task("training", total=None)
    state: dict = {"best": None}

    def on_step(info: dict) -> None:
        progress.update(
            task,
            total=epochs * info["steps"],
            advance=1,
            description=f"epoch {info['epoch']}/{epochs} loss {info['loss']:.3f}"
            + (f" best AP50 {state['best']:.3f}" if state["best"] is not None else ""),
        )

    def on_epoch(rec: dict) -> None:
        if rec["best"]:
            state["best"] = rec["val_ap50"]
        if not quiet and not show_progress:
            stderr().print(
                f"epoch {rec['epoch']}: loss {rec['loss']:.3f} val AP50 {rec['val_ap50']:.3f}"
                f"{' (best)' if rec['best'] else ''} [{rec['train_seconds'] + rec['val_seconds']:.1f}s]"
            )

    return on_step, on_epoch


def detect(
    images: Path = typer.Option(..., "--images", help="COCO file listing the images to run on.", show_default=False),
    out: Path = typer.Option(..., "--out", help="Results file (COCO results JSON).", show_default=False),
    checkpoint: Path | None = typer.Option(
        None, "--checkpoint", help="builtin: best.pt / last.pt or a run folder.", show_default=False
    ),
    backend: str = typer.Option(
        "builtin", "--backend", help="builtin, hf-grounding-dino, hf-owlv2, random-boxes or depth-blob."
    ),
    weights: Path | None = typer.Option(
        None, "--weights", help="hf-* backends: a saved model folder.", show_default=False
    ),
    prompt: str | None = typer.Option(
        None, "--prompt", help='Class names, e.g. "car. truck. traffic cone".', show_default=False
    ),
    image_root: Path | None = typer.Option(
        None,
        "--image-root",
        help="Folder the file names are relative to; default: the COCO file's folder.",
        show_default=False,
    ),
    image_field: str = typer.Option("file_name", "--image-field", help="file_name (depth) or camera_file_name."),
    score_threshold: float = options.score_threshold("Drop detections scoring below this.", 0.05),
    score_thr: float | None = options.hidden_alias("--score-thr"),
    nms_iou: float = typer.Option(0.6, "--nms-iou", help="Per-class NMS IoU threshold."),
    max_dets: int = typer.Option(100, "--max-dets", help="Keep at most this many detections per image."),
    batch: int = typer.Option(4, "--batch", help="Images per forward pass."),
    device: str | None = typer.Option(
        None, "--device", help="cpu or cuda (default: cuda when present).", show_default=False
    ),
    threads: int = typer.Option(0, "--threads", help="Torch threads on CPU; 0 = all cores."),
    seed: int = options.seed("random-boxes: seed of the boxes."),
    size_prior: Path | None = typer.Option(
        None,
        "--size-prior",
        help="random-boxes: a COCO training file whose box sizes the random boxes follow.",
        show_default=False,
    ),
    with_names: bool = typer.Option(False, "--with-names", help="Add category_name to every result."),
    overwrite: bool = options.overwrite("Replace an existing --out file."),
    json_out: bool = options.json_out("Print the summary as JSON on stdout."),
    quiet: bool = options.quiet(),
) -> None:
    from pointglip_data.detector.infer import DetectSettings
    from pointglip_data.workflows.detect import detect_to_file

    settings = DetectSettings(
        score_thr=options.pick(score_threshold, score_thr), nms_iou=nms_iou, max_dets=max_dets, batch_size=batch
    )
    with progress_bar(_show_progress(quiet, json_out)) as progress:
        task = progress.add_task(f"detect ({backend})", total=None)
        summary = detect_to_file(
            images,
            out,
            backend=backend,
            checkpoint=checkpoint,
            weights=weights,
            prompt=prompt,
            image_root=image_root,
            image_field=image_field,
            settings=settings,
            device=device,
            threads=threads,
            seed=seed,
            size_prior=size_prior,
            with_names=with_names,
            overwrite=overwrite,
            on_start=lambda n: progress.update(task, total=n),
            on_batch=lambda n: progress.advance(task, n),
        )
    if json_out:
        print_json(summary.to_dict())
    elif not quiet:
        rows = [[n, cid, summary.per_class[n]] for n, cid in zip(summary.names, summary.category_ids)]
        stdout().print(
            make_table(
                f"detect ({backend}): {summary.detections} detections on {summary.images} images "
                f"in {summary.seconds:.1f}s -> {out}",
                ["class", "category id", "detections"],
                rows,
            )
        )
        stdout().print(f"next: pointglip evaluate --gt {images} --results {out} --prompted-only --out report")


def demo(
    out: Path = typer.Option(Path("demo"), "--out", help="Folder for every stage's output."),
    tiny: bool = typer.Option(False, "--tiny", help="A minimal run (CI): fewer scenes, epochs and images."),
    shots: int = typer.Option(10, "--shots", help="K of the instances few-shot split."),
    seed: int = options.seed("Seed of every stage."),
    epochs: int | None = typer.Option(None, "--epochs", help="Override the maximum epochs.", show_default=False),
    overwrite: bool = options.overwrite("Start over in an existing --out."),
    json_out: bool = options.json_out("Print the evaluation summary as JSON on stdout."),
    quiet: bool = options.quiet("Print only the final evaluation table."),
) -> None:
    from pointglip_data.workflows.demo import DemoConfig, run_demo

    cfg = DemoConfig.tiny(seed=seed, shots=shots) if tiny else DemoConfig(seed=seed, shots=shots)
    if epochs is not None:
        cfg = cfg.with_epochs(epochs)
    talk = not (quiet or json_out)
    show_progress = _show_progress(quiet, json_out)
    with progress_bar(show_progress) as progress:
        on_step, on_epoch = training_callbacks(progress, cfg.train.epochs, show_progress=show_progress, quiet=not talk)
        result = run_demo(
            cfg,
            out,
            overwrite=overwrite,
            on_stage=(lambda name: stderr().print(f"demo: {name}")) if talk else None,
            on_step=on_step,
            on_epoch=on_epoch,
        )
    if json_out:
        print_json(result.to_dict())
        return
    stdout().print(demo_table(result))


def demo_table(result):  # noqa: ANN001, ANN201
    """The demo's result as rich renderables: AP, AP50, AP75 of the detector and both baselines, then the
    detector's AP per class, the report's path, and a note when the run was too short to mean anything."""
    from rich.console import Group

    def metric(v: float) -> str:
        return "-" if v < 0 else f"{v:.4f}"

    cfg = result.config
    head = make_table(
        f"demo: {cfg.shots}-shot split ({result.train_images} images), {result.val_images} val images, "
        f"best epoch {result.best_epoch} of {result.epochs_run}",
        ["model", "AP", "AP50", "AP75", "detections"],
        [[s.model, metric(s.ap), metric(s.ap50), metric(s.ap75), s.detections] for s in result.scores],
    )
    per_class = make_table(
        "detector per class (val)",
        ["class", "gt", "AP", "AP50", "AP75"],
        [[c.name, c.gt, metric(c.ap), metric(c.ap50), metric(c.ap75)] for c in result.per_class],
    )
    lines = [head, per_class, f"report: {result.report}"]
    if getattr(result, "scores3d", None) is not None:
        from pointglip_data.cli.lift import demo_table3d

        lines += demo_table3d(result.scores3d)
    if result.short_run:
        lines.append(
            f"note: {cfg.train.epochs} epochs check the chain, they do not train a useful detector "
            "(the full demo and docs/benchmarks.md do)"
        )
    return Group(*lines)
