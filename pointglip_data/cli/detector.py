"""`pointglip train`, `pointglip detect` and `pointglip demo`: the grounding detector from the command line."""

from __future__ import annotations

import sys
from pathlib import Path

import typer

from pointglip_data.cli import options
from pointglip_data.cli.console import make_table, print_json, progress_bar, stderr, stdout
from pointglip_data.errors import UsageError

TRAIN_HELP = """Train the built-in grounding detector, or fine-tune a pretrained Grounding DINO, on a COCO split (e.g. a fewshot split of convert's output).

--model builtin (default): GLIP's design at CPU scale: a small CNN + FPN over the depth rendering, the prompt encoded by the pretrained all-MiniLM-L6-v2 (frozen), bidirectional image-text fusion, and region-word alignment scores trained with a token-level focal loss, GIoU and centerness.

--model hf-grounding-dino --weights DIR: fine-tune a Hugging Face GroundingDinoForObjectDetection folder (loaded offline) with its own loss; AdamW with separate learning rates for backbone, text encoder and the rest; --freeze backbone,text; --tune prompt (GLIP's prompt tuning); --accumulate; CUDA, mixed precision and several GPUs (torchrun --nproc-per-node N -m pointglip_data.cli.main train ...). best/ and last/ are HF folders that `detect --backend hf-grounding-dino --weights RUN/best` runs.

Both: early stopping on validation AP50 after --patience epochs without improvement (the paper's 8). Writes into --out: best and last checkpoints, metrics.json (one record per epoch), config.json. --resume continues an interrupted run exactly (on the CPU; the same --seed and --threads give the same weights).

Example: pointglip train --train splits/instances_10shot_seed0.json --val out/coco_val.json --images out --out run
"""

DETECT_HELP = """Detect the classes a prompt names on the images of a COCO file; write standard COCO results.

--prompt "car. truck. traffic cone" (GLIP's '. ') or "car, truck" (the paper's ', '); default: the checkpoint's classes (builtin) or the COCO file's categories. A name absent from the COCO file gets a new category id (and category_name in its results).

Backends: builtin (--checkpoint from `pointglip train`); hf-grounding-dino and hf-owlv2 (--weights DIR: a Hugging Face model folder on disk, loaded offline; GPU when present); baselines random-boxes and depth-blob (a non-learned detector of above-ground blobs in the depth map).

Example: pointglip detect --checkpoint run/best.pt --images out/coco_val.json --out dets.json
"""

DEMO_HELP = """Run the whole pipeline on a fresh synthetic dataset and print the evaluation table.

synth -> convert (--scale 0.25) -> fewshot (10-shot, instances) -> train -> detect (and both baselines) -> evaluate -> report, in a few minutes on CPU. Then lift -> evaluate3d -> track -> evaluate3d --task tracking on the val boxes. Everything stays in --out: data/, converted/, splits/, run/, dets.json, baselines/, report/, boxes3d.json, report3d/, tracks.json, report_tracking/, demo.json. --tiny runs a minimal version (about a minute), as CI does.
"""


def register(app: typer.Typer) -> None:
    """Add `train`, `detect` and `demo` to `app`."""
    app.command("train", help=TRAIN_HELP, no_args_is_help=True)(train)
    app.command("detect", help=DETECT_HELP, no_args_is_help=True)(detect)
    app.command("demo", help=DEMO_HELP)(demo)


def _show_progress(quiet: bool, json_out: bool) -> bool:
    return not (quiet or json_out) and sys.stderr.isatty()


BUILTIN_DEFAULTS = {"lr": 2e-3, "batch": 8}
HF_DEFAULTS = {"lr": 1e-4, "batch": 4}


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
    model: str = typer.Option(
        "builtin",
        "--model",
        metavar="[builtin|hf-grounding-dino]",
        help="builtin (trained from scratch) or hf-grounding-dino (fine-tunes --weights).",
    ),
    weights: Path | None = typer.Option(
        None, "--weights", help="hf-grounding-dino: a saved Hugging Face model folder.", show_default=False
    ),
    epochs: int = typer.Option(60, "--epochs", help="Maximum epochs."),
    patience: int = typer.Option(8, "--patience", help="Stop after this many epochs without a better val AP50."),
    batch: int | None = typer.Option(
        None, "--batch", help="Images per step (all processes together); default 8 builtin, 4 hf.", show_default=False
    ),
    lr: float | None = typer.Option(
        None,
        "--lr",
        help="AdamW learning rate (warmup, then cosine decay); default 2e-3 builtin, 1e-4 hf (its head and fusion).",
        show_default=False,
    ),
    lr_backbone: float = typer.Option(1e-5, "--lr-backbone", help="hf: the image backbone's learning rate."),
    lr_text: float = typer.Option(1e-5, "--lr-text", help="hf: the text encoder's learning rate."),
    lr_prompt: float = typer.Option(1e-2, "--lr-prompt", help="hf --tune prompt: the prompt offset's learning rate."),
    accumulate: int = typer.Option(1, "--accumulate", help="hf: forward passes per optimiser step."),
    freeze: str = typer.Option("", "--freeze", help="hf: parts kept fixed, a comma list of backbone, text."),
    tune: str = typer.Option(
        "all", "--tune", metavar="[all|prompt]", help="hf: all, or prompt (only a learned offset on the prompt)."
    ),
    device: str = typer.Option(
        "auto", "--device", metavar="[auto|cpu|cuda]", help="hf: auto (CUDA when present), cpu or cuda."
    ),
    amp: str = typer.Option(
        "auto",
        "--amp",
        metavar="[auto|off|bf16|fp16]",
        help="hf: mixed precision auto (bf16 on CUDA), off, bf16 or fp16.",
    ),
    tf32: bool = typer.Option(True, "--tf32/--no-tf32", help="hf on CUDA: TF32 matrix products."),
    seed: int = options.seed("Seed of weights, data order and augmentation."),
    image_size: int | None = typer.Option(
        None,
        "--image-size",
        help="builtin: long side of the network input in pixels (default 320).",
        show_default=False,
    ),
    image_field: str = typer.Option(
        "file_name",
        "--image-field",
        metavar="[file_name|camera_file_name]",
        help="Image field to train on: file_name (depth) or camera_file_name (camera "
        "images; validation stays on depth: the paper's transfer setting).",
    ),
    input_encoding: str = typer.Option(
        "auto",
        "--input",
        metavar="[auto|rendering|hha]",
        help="rendering (the 8-bit depth image, as the paper), "
        "hha (rendering, height above the road, gap-closed inverse depth; needs "
        "convert's depth_file and cam_intrinsic), or auto (hha where possible).",
    ),
    text_encoder: str | None = typer.Option(
        None,
        "--text-encoder",
        metavar="[minilm|class-embedding]",
        help="builtin: minilm (pretrained, open vocabulary; default) or class-embedding (closed set).",
        show_default=False,
    ),
    separator: str | None = typer.Option(
        None,
        "--separator",
        help="builtin: prompt separator '. ' (GLIP; default) or ', ' (the paper).",
        show_default=False,
    ),
    fusion_layers: int | None = typer.Option(
        None,
        "--fusion-layers",
        help="builtin: bidirectional fusion layers (default 1; 0 disables).",
        show_default=False,
    ),
    backbone: str | None = typer.Option(
        None,
        "--backbone",
        metavar="[small|resnet18]",
        help="builtin: small (from scratch; default) or resnet18.",
        show_default=False,
    ),
    backbone_weights: Path | None = typer.Option(
        None,
        "--backbone-weights",
        help="builtin: a torchvision-format resnet18 state dict on disk to start from.",
        show_default=False,
    ),
    val_max_images: int = typer.Option(
        150, "--val-max-images", help="Score this many (seeded) val images per epoch; 0 = all."
    ),
    min_epochs: int = typer.Option(0, "--min-epochs", help="Never stop early before this epoch."),
    min_steps: int = typer.Option(
        25, "--min-steps", help="Optimiser steps per epoch at least (a small split is repeated within an epoch)."
    ),
    threads: int = typer.Option(
        0, "--threads", help="Torch threads per process; 0 = automatic (1 on machines with 2 cores or fewer)."
    ),
    resume: bool = typer.Option(False, "--resume", help="Continue the run in --out from its last checkpoint."),
    overwrite: bool = options.overwrite("Replace a run already in --out."),
    json_out: bool = options.json_out("Print the result as JSON on stdout."),
    quiet: bool = options.quiet(),
) -> None:
    import os
    from dataclasses import replace

    if resume and overwrite:
        raise UsageError("--resume and --overwrite exclude each other")
    builtin_only = {
        "--image-size": image_size,
        "--text-encoder": text_encoder,
        "--separator": separator,
        "--fusion-layers": fusion_layers,
        "--backbone": backbone,
        "--backbone-weights": backbone_weights,
    }
    hf_only = {
        "--weights": weights,
        "--lr-backbone": lr_backbone != 1e-5 or None,
        "--lr-text": lr_text != 1e-5 or None,
        "--lr-prompt": lr_prompt != 1e-2 or None,
        "--accumulate": accumulate != 1 or None,
        "--freeze": freeze or None,
        "--tune": tune != "all" or None,
        "--device": device != "auto" or None,
        "--amp": amp != "auto" or None,
        "--no-tf32": (not tf32) or None,
    }
    if model == "hf-owlv2":
        raise UsageError("--model hf-owlv2: fine-tuning OWLv2 is not implemented (docs/detector.md says why)")
    images_root = images if images is not None else train_json.parent
    show_progress = _show_progress(quiet, json_out)
    if model == "builtin":
        given = [flag for flag, v in hf_only.items() if v is not None]
        if given:
            raise UsageError(f"{', '.join(given)}: only for --model hf-grounding-dino")
        cfg = _builtin_config(
            image_size,
            input_encoding,
            text_encoder,
            separator,
            fusion_layers,
            backbone,
            epochs,
            patience,
            batch,
            lr,
            seed,
            image_field,
            val_max_images,
            min_epochs,
            threads,
        )
        cfg = replace(cfg, min_steps_per_epoch=min_steps).validate()
        result = run_training(
            cfg,
            train_json,
            val_json,
            images_root,
            out,
            backbone_weights=str(backbone_weights) if backbone_weights else None,
            resume=resume,
            overwrite=overwrite,
            show_progress=show_progress,
            quiet=quiet or json_out,
        )
    else:
        from pointglip_data.detector.finetune.config import FinetuneConfig

        given = [flag for flag, v in builtin_only.items() if v is not None]
        if given:
            raise UsageError(f"{', '.join(given)}: only for --model builtin")
        cfg = FinetuneConfig(
            model=model,
            weights=str(weights) if weights is not None else "",
            epochs=epochs,
            patience=patience,
            min_epochs=min_epochs,
            min_steps_per_epoch=min_steps,
            batch_size=batch if batch is not None else HF_DEFAULTS["batch"],
            accumulate=accumulate,
            lr=lr if lr is not None else HF_DEFAULTS["lr"],
            lr_backbone=lr_backbone,
            lr_text=lr_text,
            lr_prompt=lr_prompt,
            freeze=tuple(p.strip() for p in freeze.split(",") if p.strip()),
            tune=tune,
            seed=seed,
            image_field=image_field,
            input_encoding=input_encoding,
            val_max_images=val_max_images,
            device=device,
            amp=amp,
            tf32=tf32,
            threads=threads,
        ).validate()
        result = run_finetune(
            cfg,
            train_json,
            val_json,
            images_root,
            out,
            resume=resume,
            overwrite=overwrite,
            show_progress=show_progress,
            quiet=quiet or json_out,
        )
    if int(os.environ.get("RANK", "0")) != 0:
        return  # under torchrun only rank 0 reports
    summary = {
        "out": str(out),
        "model": model,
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
        stdout().print(f"next: {detect_hint(model, out)} --images {val_json} --out dets.json")


def detect_hint(model: str, out: Path) -> str:
    """The detect command that reads the run in `out` (the built-in run's best.pt, or an HF run's best/ folder)."""
    if model == "builtin":
        return f"pointglip detect --checkpoint {out / 'best.pt'}"
    return f"pointglip detect --backend {model} --weights {out / 'best'}"


def _builtin_config(
    image_size,
    input_encoding,
    text_encoder,
    separator,
    fusion_layers,
    backbone,
    epochs,
    patience,
    batch,
    lr,
    seed,
    image_field,
    val_max_images,
    min_epochs,
    threads,
):
    from pointglip_data.detector.config import ModelConfig, TrainConfig

    base = ModelConfig()
    return TrainConfig(
        model=ModelConfig(
            image_max_side=image_size if image_size is not None else base.image_max_side,
            input_encoding=input_encoding,
            text_encoder=text_encoder if text_encoder is not None else base.text_encoder,
            prompt_separator=separator if separator is not None else base.prompt_separator,
            fusion_layers=fusion_layers if fusion_layers is not None else base.fusion_layers,
            backbone=backbone if backbone is not None else base.backbone,
        ),
        epochs=epochs,
        patience=patience,
        batch_size=batch if batch is not None else BUILTIN_DEFAULTS["batch"],
        lr=lr if lr is not None else BUILTIN_DEFAULTS["lr"],
        seed=seed,
        image_field=image_field,
        val_max_images=val_max_images,
        min_epochs=min_epochs,
        threads=threads,
    ).validate()


def run_finetune(
    cfg, train_json, val_json, images, out, *, resume=False, overwrite=False, show_progress=False, quiet=False
):
    """The library's `detector.finetune.loop.finetune` with the same progress bar or log lines as `run_training`."""
    from pointglip_data.detector.finetune.loop import finetune

    with progress_bar(show_progress) as progress:
        on_plan, on_step, on_epoch = training_log(progress, cfg.epochs, show_progress=show_progress, quiet=quiet)
        return finetune(
            cfg,
            train_json,
            val_json,
            images,
            out,
            resume=resume,
            overwrite=overwrite,
            on_plan=on_plan,
            on_step=on_step,
            on_epoch=on_epoch,
        )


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
):
    """The library's `detector.train.train`, with a progress bar (loss, validation AP50, ETA) or a line per epoch."""
    from pointglip_data.detector.train import train as train_detector

    with progress_bar(show_progress) as progress:
        on_plan, on_step, on_epoch = training_log(progress, cfg.epochs, show_progress=show_progress, quiet=quiet)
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
            on_plan=on_plan,
            on_step=on_step,
            on_epoch=on_epoch,
        )


def training_callbacks(progress, epochs: int, *, show_progress: bool, quiet: bool):
    """`(on_step, on_epoch)` of `training_log` (for callers without a plan callback)."""
    return training_log(progress, epochs, show_progress=show_progress, quiet=quiet)[1:]


def training_log(progress, epochs: int, *, show_progress: bool, quiet: bool):
    """`(on_plan, on_step, on_epoch)` for the training loops: the plan as one line on stderr before the first step,
    then `progress` (a rich Progress) or, without a bar (a log file), one line per epoch with its time and the ETA
    of the remaining epochs (nothing but the bar, or nothing at all, when `quiet`)."""
    import time

    task = progress.add_task("training", total=None)
    state: dict = {"best": None, "epochs": epochs, "start": time.perf_counter(), "first": 0}

    def on_plan(plan) -> None:
        state["epochs"], state["first"], state["start"] = plan.epochs, plan.start_epoch, time.perf_counter()
        if quiet:
            return
        where = f"{plan.device}, {plan.threads} thread{'s' * (plan.threads != 1)}"
        if plan.processes > 1:
            where = f"{plan.processes} processes, {where} each"
        resumed = f", resuming after epoch {plan.start_epoch}" if plan.start_epoch else ""
        stderr().print(
            f"plan: at most {plan.epochs} epochs (early stop after {plan.patience} without a better val AP50)"
            f" x {plan.steps_per_epoch} steps x {plan.images_per_step} images; {plan.train_images} training images,"
            f" {plan.val_images} val images scored per epoch; {where}{resumed}",
            highlight=False,
        )

    def on_step(info: dict) -> None:
        progress.update(
            task,
            total=state["epochs"] * info["steps"],
            advance=1,
            description=f"epoch {info['epoch']}/{state['epochs']} loss {info['loss']:.3f}"
            + (f" best AP50 {state['best']:.3f}" if state["best"] is not None else ""),
        )

    def on_epoch(rec: dict) -> None:
        if rec["best"]:
            state["best"] = rec["val_ap50"]
        if quiet or show_progress:
            return
        done = rec["epoch"] - state["first"]
        per_epoch = (time.perf_counter() - state["start"]) / max(1, done)
        left = state["epochs"] - rec["epoch"]
        eta = f"; ETA {_duration(per_epoch * left)} for {left} more at most" if left else ""
        stderr().print(
            f"epoch {rec['epoch']}/{state['epochs']}: loss {rec['loss']:.3f} val AP50 {rec['val_ap50']:.3f}"
            f"{' (best)' if rec['best'] else ''} [{rec['train_seconds'] + rec['val_seconds']:.1f}s{eta}]",
            highlight=False,
        )

    return on_plan, on_step, on_epoch


def _duration(seconds: float) -> str:
    seconds = int(round(seconds))
    if seconds < 60:
        return f"{seconds}s"
    if seconds < 3600:
        return f"{seconds // 60}m{seconds % 60:02d}s"
    return f"{seconds // 3600}h{seconds % 3600 // 60:02d}m"


def detect(
    images: Path = typer.Option(..., "--images", help="COCO file listing the images to run on.", show_default=False),
    out: Path = typer.Option(..., "--out", help="Results file (COCO results JSON).", show_default=False),
    checkpoint: Path | None = typer.Option(
        None, "--checkpoint", help="builtin: best.pt / last.pt or a run folder.", show_default=False
    ),
    backend: str = typer.Option(
        "builtin",
        "--backend",
        metavar="[builtin|hf-grounding-dino|hf-owlv2|random-boxes|depth-blob]",
        help="builtin, hf-grounding-dino, hf-owlv2, random-boxes or depth-blob.",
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
    image_field: str = typer.Option(
        "file_name",
        "--image-field",
        metavar="[file_name|camera_file_name]",
        help="file_name (depth) or camera_file_name.",
    ),
    score_threshold: float = options.score_threshold("Drop detections scoring below this.", 0.05),
    score_thr: float | None = options.hidden_alias("--score-thr"),
    nms_iou: float = typer.Option(0.6, "--nms-iou", help="Per-class NMS IoU threshold."),
    max_dets: int = typer.Option(100, "--max-dets", help="Keep at most this many detections per image."),
    batch: int = typer.Option(4, "--batch", help="Images per forward pass."),
    device: str | None = typer.Option(
        None, "--device", metavar="[cpu|cuda]", help="cpu or cuda (default: cuda when present).", show_default=False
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


def demo_table(result):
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
    if getattr(result, "tracking", None) is not None:
        from pointglip_data.cli.track import demo_table_tracking

        lines += demo_table_tracking(result.tracking)
    if result.short_run:
        lines.append(
            f"note: {cfg.train.epochs} epochs check the chain, they do not train a useful detector "
            "(the full demo and docs/benchmarks.md do)"
        )
    return Group(*lines)
