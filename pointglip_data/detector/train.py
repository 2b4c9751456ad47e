"""The training loop: AdamW with warmup and cosine decay, validation AP50 after every epoch, early stopping.

Run folder: `config.json` (settings and data), `last.pt` (every epoch; resume point), `best.pt` (best validation
AP50), `metrics.json` (one record per epoch). Deterministic: weights start from `torch.manual_seed(seed)`; the
data order and augmentation of epoch e come from `numpy.random.default_rng([seed, e])`, so a resumed run repeats
an uninterrupted one exactly.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from pointglip_data import __version__
from pointglip_data.detector.checkpoint import load_checkpoint, save_checkpoint
from pointglip_data.detector.config import TrainConfig, machine_cores, to_dict, train_config_from_dict
from pointglip_data.detector.data import CocoSet, ImageCache, canvas_size, load_coco, make_sample
from pointglip_data.detector.infer import BuiltinBackend, DetectSettings, detect
from pointglip_data.detector.prompt import build_caption, normalize_name
from pointglip_data.detector.scoring import score_detections, subset_gt
from pointglip_data.errors import ModelError, OutputError, UsageError, require
from pointglip_data.io.jsonio import read_json, write_json
from pointglip_data.io.schema import validate

METRICS_FORMAT = "pointglip-train-metrics"
RUN_FILES = ("config.json", "metrics.json", "best.pt", "last.pt")
# Settings that may change when a run is resumed (a longer schedule, a different patience).
RESUMABLE = {"epochs", "patience", "min_epochs", "threads"}


@dataclass(frozen=True)
class TrainResult:
    """How a run ended: best epoch and its validation AP50, epochs run, why it stopped, wall time."""

    out_dir: Path
    best_epoch: int
    best_ap50: float
    epochs_run: int
    stopped: str
    seconds: float
    metrics: list[dict[str, Any]]


@dataclass(frozen=True)
class TrainData:
    """The training split, the validation subset and the class list (training categories in id order)."""

    train: CocoSet
    val: CocoSet
    class_names: tuple[str, ...]
    train_labels: dict[int, int]  # train category id -> class index
    val_category_ids: tuple[int, ...]  # val category id of each class
    val_images: tuple
    val_gt: dict[str, Any]


def prepare_data(
    cfg: TrainConfig,
    train_json: str | Path,
    val_json: str | Path,
    images_root: str | Path | None,
    val_images_root: str | Path | None = None,
) -> TrainData:
    """Load and check both COCO files; classes are the training file's categories (those with boxes there)."""
    train = load_coco(train_json, images_root, image_field=cfg.image_field)
    val_field = "file_name" if cfg.image_field == "camera_file_name" else cfg.image_field
    val = load_coco(val_json, val_images_root or images_root, image_field=val_field)
    if not any(len(b.category_ids) for b in train.boxes.values()):
        raise UsageError(f"{train_json}: the training split has no annotations")
    used = {int(c) for b in train.boxes.values() for c in b.category_ids}
    cats = [(cid, train.categories[cid]) for cid in sorted(train.categories) if cid in used]
    names = tuple(n for _, n in cats)
    val_by_name = val.category_id_by_name()
    missing = [n for n in names if normalize_name(n) not in val_by_name]
    if missing:
        raise UsageError(f"{val_json}: validation file has no categories named {missing} (training classes)")
    val_ids = tuple(val_by_name[normalize_name(n)] for n in names)
    ids = np.array(sorted(im.id for im in val.images))
    if cfg.val_max_images and len(ids) > cfg.val_max_images:
        ids = np.sort(np.random.default_rng([cfg.seed, 7]).choice(ids, cfg.val_max_images, replace=False))
    keep = set(ids.tolist())
    val_images = tuple(im for im in val.images if im.id in keep)
    val_gt = subset_gt(val.raw, keep, set(val_ids))
    return TrainData(train, val, names, {cid: i for i, (cid, _) in enumerate(cats)}, val_ids, val_images, val_gt)


def resolve_encoding(cfg: TrainConfig, data: TrainData) -> str:
    """The input encoding a run uses: "auto" becomes "hha" when every training and validation image has a depth file
    on disk and an intrinsic (convert's PNG output), else "rendering"; camera-image training always uses the
    rendering path (there is no depth to encode)."""
    enc = cfg.model.input_encoding
    if cfg.image_field == "camera_file_name" or enc == "rendering":
        return "rendering"
    from pointglip_data.detector.depthgeom import check_hha_inputs

    try:
        for im in list(data.train.images) + list(data.val_images):
            check_hha_inputs(im)  # an explicit hha fails here, before the run folder is touched
    except UsageError:
        if enc == "hha":
            raise
        return "rendering"
    return "hha"


def lr_at(step: int, total: int, cfg: TrainConfig) -> float:
    """Linear warmup from 10% to `lr`, then cosine decay to 5% of it at `total` steps."""
    if step < cfg.warmup_iters:
        return cfg.lr * (0.1 + 0.9 * step / max(1, cfg.warmup_iters))
    t = (step - cfg.warmup_iters) / max(1, total - cfg.warmup_iters)
    return cfg.lr * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * min(1.0, t))))


def _check_run_folder(out: Path, cfg: TrainConfig, data_record: dict, resume: bool, overwrite: bool):
    """Return the checkpoint to resume from (or None); refuse to mix runs made with other settings."""
    existing = [name for name in RUN_FILES if (out / name).exists()]
    if not existing:
        if resume:
            raise OutputError(f"{out}: nothing to resume (no last.pt)")
        return None
    if overwrite:
        for name in existing:
            (out / name).unlink()
        return None
    if not resume:
        raise OutputError(f"{out}: holds a training run ({', '.join(existing)}); pass --resume or --overwrite")
    if not (out / "last.pt").is_file():
        raise OutputError(f"{out}: no last.pt to resume from")
    ck = load_checkpoint(out / "last.pt")
    old = to_dict(train_config_from_dict(ck["config"]))
    new = to_dict(cfg)
    for key in sorted(set(old) | set(new)):
        if key not in RESUMABLE and old.get(key) != new.get(key):
            raise OutputError(
                f"{out}: the run was made with {key}={old.get(key)!r}, not {new.get(key)!r}; "
                "use the same settings to resume, or --overwrite"
            )
    if ck.get("data") != data_record:
        raise OutputError(f"{out}: the run was trained on other files ({ck.get('data')}); use --overwrite")
    return ck


def train(
    cfg: TrainConfig,
    train_json: str | Path,
    val_json: str | Path,
    images_root: str | Path | None,
    out_dir: str | Path,
    *,
    val_images_root: str | Path | None = None,
    backbone_weights: str | None = None,
    resume: bool = False,
    overwrite: bool = False,
    on_step: Callable[[dict[str, Any]], None] | None = None,
    on_epoch: Callable[[dict[str, Any]], None] | None = None,
) -> TrainResult:
    """Train the built-in detector on a COCO split with early stopping on validation AP50; see the module doc."""
    torch = require("torch", "detector")
    threads = torch.get_num_threads()
    try:
        return _train(
            cfg,
            train_json,
            val_json,
            images_root,
            out_dir,
            val_images_root=val_images_root,
            backbone_weights=backbone_weights,
            resume=resume,
            overwrite=overwrite,
            on_step=on_step,
            on_epoch=on_epoch,
        )
    finally:
        torch.set_num_threads(threads)  # the thread count is process-wide; leave it as found


def _train(
    cfg,
    train_json,
    val_json,
    images_root,
    out_dir,
    *,
    val_images_root,
    backbone_weights,
    resume,
    overwrite,
    on_step,
    on_epoch,
) -> TrainResult:  # noqa: ANN001
    torch = require("torch", "detector")
    from pointglip_data.detector.backbone import load_backbone_weights
    from pointglip_data.detector.losses import detection_loss
    from pointglip_data.detector.model import GroundingDetector

    cfg.validate()
    torch.set_num_threads(cfg.threads or machine_cores())
    data = prepare_data(cfg, train_json, val_json, images_root, val_images_root)
    cfg = replace(
        cfg, model=replace(cfg.model, class_names=data.class_names, input_encoding=resolve_encoding(cfg, data))
    )
    out = Path(out_dir)
    data_record = {
        "train": str(Path(train_json).resolve()),
        "val": str(Path(val_json).resolve()),
        "images": str(Path(images_root).resolve()) if images_root else None,
    }
    torch.manual_seed(cfg.seed)
    model = GroundingDetector(cfg.model)
    if backbone_weights and not resume:  # a resumed run takes its weights from last.pt
        load_backbone_weights(model.backbone, backbone_weights)
    ck = _check_run_folder(out, cfg, data_record, resume, overwrite)
    params = [p for p in model.parameters() if p.requires_grad]
    decay = [p for p in params if p.ndim > 1]
    no_decay = [p for p in params if p.ndim <= 1]
    opt = torch.optim.AdamW(
        [{"params": decay, "weight_decay": cfg.weight_decay}, {"params": no_decay, "weight_decay": 0.0}], lr=cfg.lr
    )
    metrics: list[dict[str, Any]] = []
    best_ap50, best_epoch, bad_epochs, start_epoch = -1.0, -1, 0, 0
    if ck is not None:
        model.load_trainable_state(ck["model_state"])
        opt.load_state_dict(ck["optimizer"])
        metrics = list(ck["metrics"])
        best_ap50, best_epoch, bad_epochs = ck["best_ap50"], ck["best_epoch"], ck["bad_epochs"]
        start_epoch = ck["epoch"] + 1
    write_json(out / "config.json", {"config": to_dict(cfg), "data": data_record, "toolkit_version": __version__})

    train_images = sorted(data.train.images, key=lambda im: im.id)
    cache = ImageCache(cfg.model.image_max_side, encoding=cfg.model.input_encoding)
    val_cache = ImageCache(cfg.model.image_max_side, encoding=cfg.model.input_encoding)
    canvas = tuple(
        max(c) for c in zip(*[canvas_size(im.width, im.height, cfg.model.image_max_side)[1:] for im in train_images])
    )
    # A few-shot split is a handful of batches; it is repeated (fresh order and augmentation each pass) so an epoch
    # has at least `min_steps_per_epoch` steps and validation does not dominate the run.
    iters = max(math.ceil(len(train_images) / cfg.batch_size), cfg.min_steps_per_epoch)
    total_steps = cfg.epochs * iters
    t_run = time.perf_counter()
    stopped = ck["stopped"] if ck is not None else "running"
    if stopped == "patience":
        start_epoch = cfg.epochs  # that run already ended by early stopping; nothing left to do
    for epoch in range(start_epoch, cfg.epochs):
        rng = np.random.default_rng([cfg.seed, epoch])
        torch.manual_seed(cfg.seed * 100_003 + epoch)
        passes = math.ceil(iters * cfg.batch_size / len(train_images))
        order = np.concatenate([rng.permutation(len(train_images)) for _ in range(passes)])
        model.train()
        t0 = time.perf_counter()
        sums = {"total": 0.0, "cls": 0.0, "box": 0.0, "ctr": 0.0}
        for it in range(iters):
            step = epoch * iters + it
            lr = lr_at(step, total_steps, cfg)
            for group in opt.param_groups:
                group["lr"] = lr
            idx = order[it * cfg.batch_size : (it + 1) * cfg.batch_size]
            images, targets, encoded = _batch(
                cfg, data, [train_images[i] for i in idx], cache, canvas, rng, model.text_encoder
            )
            outputs = model(images, encoded)
            losses = detection_loss(
                outputs,
                targets,
                encoded.positive_map,
                encoded.mask,
                anchor_scale=cfg.model.anchor_scale,
                topk=cfg.model.atss_topk,
            )
            if not torch.isfinite(losses["total"]):
                raise ModelError(
                    f"training diverged at epoch {epoch + 1}, step {it + 1} (loss {float(losses['total'])}); lower --lr"
                )
            opt.zero_grad(set_to_none=True)
            losses["total"].backward()
            torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip)
            opt.step()
            for k in sums:
                sums[k] += float(losses[k].detach())
            if on_step is not None:
                on_step({"epoch": epoch + 1, "step": it + 1, "steps": iters, "loss": float(losses["total"].detach())})
        train_seconds = time.perf_counter() - t0
        t1 = time.perf_counter()
        scores, n_results = _validate(model, cfg, data, val_cache)
        val_seconds = time.perf_counter() - t1
        improved = scores.ap50 > best_ap50
        if improved:
            best_ap50, best_epoch, bad_epochs = scores.ap50, epoch + 1, 0
        else:
            bad_epochs += 1
        record = {
            "epoch": epoch + 1,
            "lr": lr,
            "loss": sums["total"] / iters,
            "loss_cls": sums["cls"] / iters,
            "loss_box": sums["box"] / iters,
            "loss_ctr": sums["ctr"] / iters,
            "val_ap": scores.ap,
            "val_ap50": scores.ap50,
            "val_ap75": scores.ap75,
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
        payload = {
            "config": to_dict(cfg),
            "data": data_record,
            "model_state": model.trainable_state(),
            "optimizer": opt.state_dict(),
            "epoch": epoch,
            "best_ap50": best_ap50,
            "best_epoch": best_epoch,
            "bad_epochs": bad_epochs,
            "metrics": metrics,
            "stopped": stopped,
        }
        if improved:
            save_checkpoint(out / "best.pt", payload)
        save_checkpoint(out / "last.pt", payload)
        _write_metrics(out, cfg, data, data_record, metrics, best_epoch, best_ap50, stopped)
        if on_epoch is not None:
            on_epoch(record)
        if stopped == "patience":
            break
    _write_metrics(out, cfg, data, data_record, metrics, best_epoch, best_ap50, stopped)
    return TrainResult(out, best_epoch, best_ap50, len(metrics), stopped, time.perf_counter() - t_run, metrics)


def _batch(
    cfg: TrainConfig,
    data: TrainData,
    images: list,
    cache: ImageCache,
    canvas: tuple[int, int],
    rng: np.random.Generator,
    text_encoder: Any,
):
    """One training step's input: augmented images (B, 3, H, W) uint8, their targets, and the caption encoded with
    the classes in a fresh order (each box's label is its class's position in that caption)."""
    torch = require("torch", "detector")
    from pointglip_data.detector.losses import Targets

    samples = [
        make_sample(
            im,
            cache,
            data.train.boxes[im.id],
            data.train_labels,
            canvas,
            rng,
            hflip=cfg.hflip,
            scale_jitter=cfg.scale_jitter,
        )
        for im in images
    ]
    names = data.class_names
    perm = rng.permutation(len(names)) if cfg.shuffle_prompt else np.arange(len(names))
    rank = np.argsort(perm)  # class index -> its position in this batch's caption
    encoded = text_encoder.encode(build_caption([names[i] for i in perm], cfg.model.prompt_separator))
    batch = torch.from_numpy(np.stack([s.image for s in samples])).permute(0, 3, 1, 2)
    targets = [
        Targets(torch.from_numpy(s.boxes_xyxy), torch.from_numpy(rank[s.labels]), torch.from_numpy(s.crowd_xyxy))
        for s in samples
    ]
    return batch, targets, encoded


def _validate(model: Any, cfg: TrainConfig, data: TrainData, cache: ImageCache):
    """Detect on the validation subset and score it: (Scores, number of detections)."""
    model.eval()
    backend = BuiltinBackend(model, cfg, cache=cache)
    results = detect(
        backend,
        data.val_images,
        list(data.class_names),
        data.val_category_ids,
        DetectSettings(score_thr=cfg.val_score_thr, batch_size=cfg.batch_size),
    )
    return score_detections(data.val_gt, results), len(results)


def _write_metrics(
    out: Path,
    cfg: TrainConfig,
    data: TrainData,
    data_record: dict,
    metrics: list,
    best_epoch: int,
    best_ap50: float,
    stopped: str,
) -> None:
    doc = {
        "format": METRICS_FORMAT,
        "format_version": 1,
        "toolkit_version": __version__,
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


def read_metrics(run_dir: str | Path) -> dict[str, Any]:
    """The `metrics.json` of a run folder."""
    return read_json(Path(run_dir) / "metrics.json", error=OutputError, what="training metrics")
