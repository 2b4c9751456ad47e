"""The fine-tuning loop of a Hugging Face Grounding DINO: the built-in detector's schedule and early stopping.

Run folder: `config.json`, `metrics.json` (the train_metrics schema), `best/` (best validation AP50) and `last/`
(every epoch; with `training_state.pt`, the resume point), both HF folders. Deterministic on CPU: the data order
and augmentation of epoch e come from `numpy.random.default_rng([seed, e])` and dropout from
`torch.manual_seed(seed * 100_003 + e)`, so a resumed run repeats an uninterrupted one bit for bit.
"""

from __future__ import annotations

import math
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from pointglip_data import __version__
from pointglip_data.detector.finetune.config import RESUMABLE, FinetuneConfig, finetune_config_from_dict, to_dict
from pointglip_data.detector.finetune.distributed import Dist, close, init_distributed, shard
from pointglip_data.errors import ModelError, OutputError, UsageError, require
from pointglip_data.io.jsonio import write_json
from pointglip_data.io.schema import validate

RUN_ENTRIES = ("config.json", "metrics.json", "best", "last")
STATE_FILE = "training_state.pt"
METRICS_FORMAT = "pointglip-train-metrics"


@dataclass(frozen=True)
class Plan:
    """What a run will do, known before its first step: epochs, optimiser steps per epoch, images, processes."""

    epochs: int
    start_epoch: int
    steps_per_epoch: int
    images_per_step: int
    train_images: int
    val_images: int
    processes: int
    device: str


def lr_factor(step: int, total: int, warmup: int) -> float:
    """Linear warmup from 10 % over `warmup` steps, then cosine decay to 5 % at `total` (the built-in's shape)."""
    if step < warmup:
        return 0.1 + 0.9 * step / max(1, warmup)
    t = (step - warmup) / max(1, total - warmup)
    return 0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * min(1.0, t)))


def pick_device(cfg: FinetuneConfig, dist_local_rank: int = 0) -> Any:
    torch = require("torch", "detector")
    if cfg.device == "cuda" and not torch.cuda.is_available():
        raise UsageError("--device cuda: no CUDA device is visible to torch")
    if cfg.device == "cuda" or (cfg.device == "auto" and torch.cuda.is_available()):
        return torch.device("cuda", dist_local_rank)
    return torch.device("cpu")


def amp_dtype(cfg: FinetuneConfig, device: Any) -> Any:
    """The autocast dtype (None: full precision). auto: bf16 on CUDA devices that support it, else off."""
    torch = require("torch", "detector")
    mode = cfg.amp
    if mode == "auto":
        mode = "bf16" if device.type == "cuda" and torch.cuda.is_bf16_supported() else "off"
    return {"off": None, "bf16": torch.bfloat16, "fp16": torch.float16}[mode]


class TrainModule(require("torch", "detector").nn.Module):
    """The HF model and the optional prompt offset as one module (what DDP wraps); forward returns the model's
    own loss (transformers' Hungarian matching, token focal loss, L1 + GIoU, auxiliary and encoder terms)."""

    def __init__(self, model: Any, prompt: Any) -> None:
        super().__init__()
        self.hf = model
        self.prompt = prompt

    def forward(self, inputs: dict[str, Any], labels: list[dict[str, Any]]):  # noqa: ANN201
        out = self.hf(**inputs, labels=labels)
        return out.loss, out.loss_dict


def finetune(
    cfg: FinetuneConfig,
    train_json: str | Path,
    val_json: str | Path,
    images_root: str | Path | None,
    out_dir: str | Path,
    *,
    val_images_root: str | Path | None = None,
    resume: bool = False,
    overwrite: bool = False,
    on_plan: Callable[[Plan], None] | None = None,
    on_step: Callable[[dict[str, Any]], None] | None = None,
    on_epoch: Callable[[dict[str, Any]], None] | None = None,
):
    """Fine-tune the HF model of `cfg.weights` on a COCO split with early stopping on validation AP50.

    Returns `detector.train.TrainResult`. Under torchrun every process calls this; only rank 0 writes.
    """
    torch = require("torch", "detector")
    threads = torch.get_num_threads()
    cfg.validate()
    device = pick_device(cfg, 0)
    dist = init_distributed(device.type == "cuda")
    try:
        return _finetune(
            cfg,
            dist,
            train_json,
            val_json,
            images_root,
            out_dir,
            val_images_root,
            resume,
            overwrite,
            on_plan,
            on_step,
            on_epoch,
        )
    finally:
        torch.set_num_threads(threads)
        close(dist)


def _finetune(
    cfg,
    dist,
    train_json,
    val_json,
    images_root,
    out_dir,
    val_images_root,
    resume,
    overwrite,
    on_plan,
    on_step,
    on_epoch,
):  # noqa: ANN001, ANN202, PLR0913
    torch = require("torch", "detector")
    from pointglip_data.detector.backends.hf_common import load_hf_folder
    from pointglip_data.detector.config import default_train_threads
    from pointglip_data.detector.finetune import inputs as fin
    from pointglip_data.detector.finetune.model import PromptOffset, load_prompt_offset, param_groups, set_trainable
    from pointglip_data.detector.train import TrainResult, prepare_data, resolve_encoding

    device = pick_device(cfg, dist.local_rank)
    torch.set_num_threads(cfg.threads or default_train_threads(dist.world))
    if device.type == "cuda":
        torch.backends.cuda.matmul.allow_tf32 = cfg.tf32
        torch.backends.cudnn.allow_tf32 = cfg.tf32
    data = prepare_data(cfg, train_json, val_json, images_root, val_images_root)
    encoding = resolve_encoding(
        SimpleNamespace(model=SimpleNamespace(input_encoding=cfg.input_encoding), image_field=cfg.image_field), data
    )
    cfg = replace(cfg, input_encoding=encoding)
    shard(cfg.batch_size, dist)  # refuse an uneven split before anything is loaded
    out = Path(out_dir)
    data_record = {
        "train": str(Path(train_json).resolve()),
        "val": str(Path(val_json).resolve()),
        "images": str(Path(images_root).resolve()) if images_root else None,
        "weights": str(Path(cfg.weights).resolve()),
    }
    model, processor, _ = load_hf_folder(cfg.weights, "grounding-dino", "GroundingDinoForObjectDetection", "cpu")
    max_len = int(model.config.max_text_len)
    names = tuple(data.class_names)
    encoded = fin.encode_caption(processor.tokenizer, names, max_len)
    fin.check_caption(encoded, max_len)
    state = _check_run_folder(out, cfg, data_record, resume, overwrite, dist)
    if state is not None:  # weights (and the prompt offset) come from last/, the rest from its training state
        model, processor, _ = load_hf_folder(out / "last", "grounding-dino", "GroundingDinoForObjectDetection", "cpu")
    model.config.auxiliary_loss = cfg.aux_loss
    prompt = None
    if cfg.tune == "prompt":
        prompt = load_prompt_offset(out / "last", model) if state is not None else None
        if prompt is None:
            prompt = PromptOffset(encoded.input_ids.shape[1], model.config.d_model, names).attach(model)
    set_trainable(model, cfg.freeze, cfg.tune)
    module = TrainModule(model, prompt).to(device)
    opt = torch.optim.AdamW(param_groups(model, prompt, cfg), lr=cfg.lr, weight_decay=cfg.weight_decay)
    dtype = amp_dtype(cfg, device)
    scaler = torch.amp.GradScaler(device.type, enabled=dtype == torch.float16)
    metrics: list[dict[str, Any]] = []
    best_ap50, best_epoch, bad_epochs, start_epoch, stopped = -1.0, -1, 0, 0, "running"
    if state is not None:
        opt.load_state_dict(state["optimizer"])
        if state.get("scaler"):
            scaler.load_state_dict(state["scaler"])
        metrics = list(state["metrics"])
        best_ap50, best_epoch, bad_epochs = state["best_ap50"], state["best_epoch"], state["bad_epochs"]
        start_epoch, stopped = state["epoch"] + 1, state["stopped"]
    trained = module
    if dist.world > 1:
        trained = torch.nn.parallel.DistributedDataParallel(
            module, device_ids=[device.index] if device.type == "cuda" else None, find_unused_parameters=True
        )
    if dist.main:
        write_json(out / "config.json", {"config": to_dict(cfg), "data": data_record, "toolkit_version": __version__})

    train_images = sorted(data.train.images, key=lambda im: im.id)
    cache = fin.InputCache("rendering" if cfg.image_field == "camera_file_name" else encoding)
    per_step = cfg.batch_size * cfg.accumulate
    iters = max(math.ceil(len(train_images) / per_step), cfg.min_steps_per_epoch)
    total_steps = cfg.epochs * iters
    if stopped == "patience":
        start_epoch = cfg.epochs  # that run already ended by early stopping
    if on_plan is not None and dist.main:
        on_plan(
            Plan(
                cfg.epochs,
                start_epoch,
                iters,
                per_step,
                len(train_images),
                len(data.val_images),
                dist.world,
                str(device),
            )
        )
    captions: dict[tuple[int, ...], Any] = {}
    part = shard(cfg.batch_size, dist)
    params = [p for g in opt.param_groups for p in g["params"]]
    t_run = time.perf_counter()
    for epoch in range(start_epoch, cfg.epochs):
        rng = np.random.default_rng([cfg.seed, epoch])
        torch.manual_seed(cfg.seed * 100_003 + epoch + 7_919 * dist.rank)
        passes = math.ceil(iters * per_step / len(train_images))
        order = np.concatenate([rng.permutation(len(train_images)) for _ in range(passes)])
        module.train()
        t0 = time.perf_counter()
        sums = {"loss": 0.0, "loss_cls": 0.0, "loss_box": 0.0, "loss_giou": 0.0}
        for it in range(iters):
            step = epoch * iters + it
            factor = lr_factor(step, total_steps, cfg.warmup_iters)
            for group in opt.param_groups:
                group["lr"] = group["base_lr"] * factor
            passes_of_step = []
            for k in range(cfg.accumulate):
                start = (it * cfg.accumulate + k) * cfg.batch_size
                chunk = [train_images[i] for i in order[start : start + cfg.batch_size]]
                aug = fin.draw_augment(rng, len(chunk), len(names), cfg)
                passes_of_step.append((chunk, aug))
            # transformers normalises each pass's loss by its own box count; weight passes so the step's loss is
            # (sum of all terms) / (boxes of the whole step), as one pass over the global batch gives.
            counts = [[_n_boxes(data, im, aug.flips[j]) for j, im in enumerate(chunk)] for chunk, aug in passes_of_step]
            n_step = max(1, sum(sum(c) for c in counts))
            opt.zero_grad(set_to_none=True)
            step_parts = {k: 0.0 for k in sums}
            for k, (chunk, aug) in enumerate(passes_of_step):
                key = tuple(aug.class_order.tolist())
                if key not in captions:
                    captions[key] = fin.encode_caption(
                        processor.tokenizer, [names[i] for i in aug.class_order], max_len
                    )
                mine = chunk[part]
                inputs, labels = fin.make_batch(
                    processor,
                    captions[key],
                    mine,
                    [data.train.boxes[im.id] for im in mine],
                    cache,
                    data.train_labels,
                    aug,
                    aug.flips[part],
                )
                inputs = {n: v.to(device) for n, v in inputs.items()}
                labels = [{n: v.to(device) for n, v in lab.items()} for lab in labels]
                weight = max(1, sum(counts[k][part])) * dist.world / n_step
                sync = k == cfg.accumulate - 1 or dist.world == 1
                ctx = trained.no_sync() if not sync else _null()
                with ctx:
                    with torch.autocast(device.type, dtype=dtype or torch.float32, enabled=dtype is not None):
                        loss, parts = trained(inputs, labels)
                    if not torch.isfinite(loss):
                        raise ModelError(
                            f"training diverged at epoch {epoch + 1}, step {it + 1} (loss {float(loss)}); lower --lr"
                        )
                    scaler.scale(loss * weight).backward()
                step_parts["loss"] += float(loss.detach()) * weight / dist.world
                step_parts["loss_cls"] += float(parts["loss_ce"].detach()) * weight / dist.world
                step_parts["loss_box"] += float(parts["loss_bbox"].detach()) * weight / dist.world
                step_parts["loss_giou"] += float(parts["loss_giou"].detach()) * weight / dist.world
            scaler.unscale_(opt)
            torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip)
            scaler.step(opt)
            scaler.update()
            for k in sums:
                sums[k] += step_parts[k]
            if on_step is not None and dist.main:
                on_step({"epoch": epoch + 1, "step": it + 1, "steps": iters, "loss": step_parts["loss"]})
        train_seconds = time.perf_counter() - t0
        t1 = time.perf_counter()
        scores = None
        if dist.main:
            scores = _validate(model, processor, prompt, cfg, data, device, encoding)
        scores = dist.broadcast(scores)
        val_seconds = time.perf_counter() - t1
        (ap, ap50, ap75), n_results = scores
        improved = ap50 > best_ap50
        if improved:
            best_ap50, best_epoch, bad_epochs = ap50, epoch + 1, 0
        else:
            bad_epochs += 1
        # Rank-0 losses only; the other processes' parts enter through the gradient.
        record = {
            "epoch": epoch + 1,
            "lr": opt.param_groups[-1]["lr"],  # the head's (or the prompt offset's) learning rate
            **{k: v / iters for k, v in sums.items()},
            "val_ap": ap,
            "val_ap50": ap50,
            "val_ap75": ap75,
            "val_detections": n_results,
            "train_seconds": round(train_seconds, 3),
            "val_seconds": round(val_seconds, 3),
            "best": improved,
        }
        metrics.append(record)
        if epoch + 1 >= cfg.min_epochs and bad_epochs >= cfg.patience:
            stopped = "patience"
        elif epoch + 1 == cfg.epochs:
            stopped = "max-epochs"
        if dist.main:
            _save(
                out,
                model,
                processor,
                prompt,
                cfg,
                data,
                data_record,
                encoding,
                epoch,
                ap50,
                improved,
                {
                    "config": to_dict(cfg),
                    "data": data_record,
                    "optimizer": opt.state_dict(),
                    "scaler": scaler.state_dict() if scaler.is_enabled() else None,
                    "epoch": epoch,
                    "best_ap50": best_ap50,
                    "best_epoch": best_epoch,
                    "bad_epochs": bad_epochs,
                    "metrics": metrics,
                    "stopped": stopped,
                },
            )
            _write_metrics(out, cfg, data, data_record, metrics, best_epoch, best_ap50, stopped)
            if on_epoch is not None:
                on_epoch(record)
        dist.barrier()
        if stopped == "patience":
            break
    if dist.main:
        _write_metrics(out, cfg, data, data_record, metrics, best_epoch, best_ap50, stopped)
    return TrainResult(out, best_epoch, best_ap50, len(metrics), stopped, time.perf_counter() - t_run, metrics)


class _null:
    def __enter__(self):  # noqa: ANN204
        return self

    def __exit__(self, *exc):  # noqa: ANN002, ANN204
        return False


def _n_boxes(data: Any, image: Any, flip: bool) -> int:
    from pointglip_data.detector.finetune.inputs import image_labels

    b = data.train.boxes[image.id]
    return len(image_labels(b, data.train_labels, np.arange(len(data.class_names)), image.width, image.height, flip)[0])


def _validate(model, processor, prompt, cfg, data, device, encoding):  # noqa: ANN001, ANN202
    """Detect on the validation subset through `detect`'s own hf-grounding-dino path and score it."""
    torch = require("torch", "detector")
    from pointglip_data.detector.finetune.model import FinetuneRecord
    from pointglip_data.detector.finetune.predict import FinetunedGroundingDino
    from pointglip_data.detector.infer import DetectSettings, detect
    from pointglip_data.detector.scoring import score_detections

    model.eval()
    record = FinetuneRecord(encoding, tuple(data.class_names), prompt.names if prompt is not None else None)
    backend = FinetunedGroundingDino(model, processor, device, record)
    with torch.no_grad():
        results = detect(
            backend,
            data.val_images,
            list(data.class_names),
            data.val_category_ids,
            DetectSettings(score_thr=cfg.val_score_thr, batch_size=4),
        )
    s = score_detections(data.val_gt, results)
    return (s.ap, s.ap50, s.ap75), len(results)


def _save(out, model, processor, prompt, cfg, data, data_record, encoding, epoch, ap50, improved, state):  # noqa: ANN001, ANN202, PLR0913
    from pointglip_data.detector.finetune.model import save_folder

    record = {
        "model": cfg.model,
        "input_encoding": encoding,
        "classes": list(data.class_names),
        "epoch": epoch + 1,
        "val_ap50": ap50,
        "config": to_dict(cfg),
        "data": data_record,
    }
    if improved:
        save_folder(out / "best", model, processor, record, prompt)
    save_folder(out / "last", model, processor, record, prompt, {STATE_FILE: state})


def _check_run_folder(out: Path, cfg: FinetuneConfig, data_record: dict, resume: bool, overwrite: bool, dist: Dist):
    """The training state to resume from (or None); refuse to mix runs made with other settings."""
    torch = require("torch", "detector")
    existing = [name for name in RUN_ENTRIES if (out / name).exists()]
    if not existing:
        if resume:
            raise OutputError(f"{out}: nothing to resume (no last/)")
        return None
    if overwrite:
        dist.barrier()
        if dist.main:
            for name in existing:
                path = out / name
                shutil.rmtree(path) if path.is_dir() else path.unlink()
        dist.barrier()
        return None
    if not resume:
        raise OutputError(f"{out}: holds a training run ({', '.join(existing)}); pass --resume or --overwrite")
    path = out / "last" / STATE_FILE
    if not path.is_file():
        raise OutputError(f"{out}: no last/{STATE_FILE} to resume from")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - torch raises several types for corrupt files
        raise OutputError(f"{path}: cannot read the training state ({type(exc).__name__})") from None
    old = to_dict(finetune_config_from_dict(state["config"]))
    new = to_dict(cfg)
    for key in sorted(set(old) | set(new)):
        if key not in RESUMABLE and old.get(key) != new.get(key):
            raise OutputError(
                f"{out}: the run was made with {key}={old.get(key)!r}, not {new.get(key)!r}; "
                "use the same settings to resume, or --overwrite"
            )
    if state.get("data") != data_record:
        raise OutputError(f"{out}: the run was trained on other files ({state.get('data')}); use --overwrite")
    return state


def _write_metrics(out, cfg, data, data_record, metrics, best_epoch, best_ap50, stopped) -> None:  # noqa: ANN001
    doc = {
        "format": METRICS_FORMAT,
        "format_version": 1,
        "toolkit_version": __version__,
        "model": cfg.model,
        "config": to_dict(cfg),
        "data": data_record,
        "classes": list(data.class_names),
        "train_images": len(data.train.images),
        "val_images": len(data.val_images),
        "best_epoch": best_epoch,
        "best_val_ap50": best_ap50,
        "stopped": stopped,
        "epochs": metrics,
    }
    validate(doc, "train_metrics")
    write_json(out / "metrics.json", doc)
