"""The training loop: AdamW with warmup and cosine decay, validation AP50 after every epoch, early stopping.

Run folder: `config.json` (settings and data), `last.pt` (every epoch; resume point), `best.pt` (best validation
AP50), `metrics.json` (one record per epoch). Deterministic: weights start from `torch.manual_seed(seed)`; the
data order and augmentation of epoch e come from `numpy.random.default_rng([seed, e])`, so a resumed run repeats
an uninterrupted one exactly.

The pieces every training loop shares (the Hugging Face fine-tuning of `detector.finetune.loop` too): `Plan` (what
a run will do, reported before its first step), `epoch_order`, `steps_per_epoch`, `StopState` (early stopping),
`check_run_folder` (refuse to mix runs; resume point) and `write_metrics`.
"""

from __future__ import annotations

import math
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from pointglip_data import __version__
from pointglip_data.detector.checkpoint import load_checkpoint, save_checkpoint
from pointglip_data.detector.config import TrainConfig, default_train_threads, to_dict, train_config_from_dict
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
class Plan:
    """What a run will do, known before its first step: epochs (at most), optimiser steps per epoch, images per
    step, the split sizes, processes and where it runs; `start_epoch` > 0 when resumed."""

    epochs: int
    start_epoch: int
    steps_per_epoch: int
    images_per_step: int
    train_images: int
    val_images: int
    processes: int
    device: str
    threads: int
    patience: int


@dataclass
class StopState:
    """Early stopping on validation AP50: the best epoch so far (1-based), epochs since, and why the run ended
    ("running", "patience" after `patience` epochs without a better AP50, "max-epochs")."""

    best_ap50: float = -1.0
    best_epoch: int = -1
    bad_epochs: int = 0
    stopped: str = "running"

    def update(self, epoch: int, ap50: float, cfg: Any) -> bool:
        """Record epoch `epoch` (1-based) scoring `ap50`; True when it is the best so far."""
        improved = ap50 > self.best_ap50
        if improved:
            self.best_ap50, self.best_epoch, self.bad_epochs = ap50, epoch, 0
        else:
            self.bad_epochs += 1
        if epoch >= cfg.min_epochs and self.bad_epochs >= cfg.patience:
            self.stopped = "patience"
        elif epoch == cfg.epochs:
            self.stopped = "max-epochs"
        else:
            self.stopped = "running"  # a resumed run with a longer schedule is running again
        return improved

    def to_dict(self) -> dict[str, Any]:
        return {
            "best_ap50": self.best_ap50,
            "best_epoch": self.best_epoch,
            "bad_epochs": self.bad_epochs,
            "stopped": self.stopped,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> StopState:
        return cls(data["best_ap50"], data["best_epoch"], data["bad_epochs"], data["stopped"])


def steps_per_epoch(n_images: int, images_per_step: int, min_steps: int) -> int:
    """Optimiser steps of an epoch: one pass over the split, and at least `min_steps` (a few-shot split is repeated,
    fresh order and augmentation each pass, so validation does not dominate the run)."""
    return max(math.ceil(n_images / images_per_step), min_steps)


def epoch_order(seed: int, epoch: int, n_images: int, n_needed: int) -> tuple[np.random.Generator, np.ndarray]:
    """The epoch's generator (`default_rng([seed, epoch])`, also used for its augmentation) and image order: whole
    permutations of the split concatenated until `n_needed` indices are there."""
    rng = np.random.default_rng([seed, epoch])
    passes = math.ceil(n_needed / n_images)
    return rng, np.concatenate([rng.permutation(n_images) for _ in range(passes)])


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


def check_run_folder(
    out: Path,
    entries: tuple[str, ...],
    *,
    resume: bool,
    overwrite: bool,
    resume_point: str,
    load_resume_point: Callable[[], dict],
    config: dict,
    resumable: set[str],
    data_record: dict,
    may_delete: bool = True,
) -> dict | None:
    """The saved state to resume from (a dict holding at least "config" and "data"), or None for a fresh run.

    Refuses a folder holding a run unless `resume` (then the settings outside `resumable` and the data must match)
    or `overwrite` (then `entries` are deleted, by the process with `may_delete`).
    """
    existing = [name for name in entries if (out / name).exists()]
    if existing == ["config.json"]:
        existing = []  # written as a run starts: that run failed or was stopped before its first epoch ended
    if not existing:
        if resume:
            raise OutputError(f"{out}: nothing to resume (no {resume_point})")
        return None
    if overwrite:
        if may_delete:
            for name in existing:
                path = out / name
                shutil.rmtree(path) if path.is_dir() else path.unlink()
        return None
    if not resume:
        raise OutputError(f"{out}: holds a training run ({', '.join(existing)}); pass --resume or --overwrite")
    if not (out / resume_point).exists():
        raise OutputError(f"{out}: no {resume_point} to resume from")
    state = load_resume_point()
    old = state["config"]
    for key in sorted(set(old) | set(config)):
        if key not in resumable and old.get(key) != config.get(key):
            raise OutputError(
                f"{out}: the run was made with {key}={old.get(key)!r}, not {config.get(key)!r}; "
                "use the same settings to resume, or --overwrite"
            )
    if state.get("data") != data_record:
        raise OutputError(f"{out}: the run was trained on other files ({state.get('data')}); use --overwrite")
    return state


def _load_builtin_state(path: Path) -> dict:
    ck = load_checkpoint(path)
    return {**ck, "config": to_dict(train_config_from_dict(ck["config"]))}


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
    on_plan: Callable[[Plan], None] | None = None,
    on_step: Callable[[dict[str, Any]], None] | None = None,
    on_epoch: Callable[[dict[str, Any]], None] | None = None,
) -> TrainResult:
    """Train the built-in detector on a COCO split with early stopping on validation AP50; see the module doc.

    `on_plan(Plan)` is called once before the first step, `on_step` after every step, `on_epoch(record)` after
    every epoch's validation (the record metrics.json gets).
    """
    torch = require("torch", "detector")
    threads = torch.get_num_threads()
    try:
        cfg.validate()
        torch.set_num_threads(cfg.threads or default_train_threads())
        made = _first_missing(Path(out_dir))
        run = _setup(
            cfg, train_json, val_json, images_root, out_dir, val_images_root, backbone_weights, resume, overwrite
        )
        try:
            return _run_epochs(run, on_plan, on_step, on_epoch)
        except BaseException:
            _remove_unstarted_run(run.out, made)
            raise
    finally:
        torch.set_num_threads(threads)  # the thread count is process-wide; leave it as found


def _first_missing(path: Path) -> Path | None:
    """The outermost folder of `path` that does not exist yet (what a run creates), or None."""
    missing = None
    for p in (path, *path.parents):
        if p.exists():
            break
        missing = p
    return missing


def _remove_unstarted_run(out: Path, made: Path | None) -> None:
    """After a failure before the first epoch's checkpoint: remove the config.json the run wrote (and the folders
    this run made, when empty), so the failed run leaves nothing behind."""
    if any((out / name).exists() for name in RUN_FILES if name != "config.json"):
        return
    (out / "config.json").unlink(missing_ok=True)
    if made is None:
        return
    for p in (out, *out.parents):
        try:
            p.rmdir()
        except OSError:
            return  # not empty: something else is in it
        if p == made:
            return


@dataclass
class _Run:
    """A built-in run ready to train: settings, data, model, optimiser, where it resumes, the run folder."""

    cfg: TrainConfig
    data: TrainData
    data_record: dict
    out: Path
    model: Any
    opt: Any
    params: list
    metrics: list
    stop: StopState
    start_epoch: int


def _setup(cfg, train_json, val_json, images_root, out_dir, val_images_root, backbone_weights, resume, overwrite):
    """Check the inputs and the run folder (before anything is written), build the model and optimiser, and
    restore them from last.pt when resuming."""
    torch = require("torch", "detector")
    from pointglip_data.detector.backbone import load_backbone_weights
    from pointglip_data.detector.model import GroundingDetector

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
    ck = check_run_folder(
        out,
        RUN_FILES,
        resume=resume,
        overwrite=overwrite,
        resume_point="last.pt",
        load_resume_point=lambda: _load_builtin_state(out / "last.pt"),
        config=to_dict(cfg),
        resumable=RESUMABLE,
        data_record=data_record,
    )
    params = [p for p in model.parameters() if p.requires_grad]
    decay = [p for p in params if p.ndim > 1]
    no_decay = [p for p in params if p.ndim <= 1]
    opt = torch.optim.AdamW(
        [{"params": decay, "weight_decay": cfg.weight_decay}, {"params": no_decay, "weight_decay": 0.0}], lr=cfg.lr
    )
    metrics: list[dict[str, Any]] = []
    stop, start_epoch = StopState(), 0
    if ck is not None:
        model.load_trainable_state(ck["model_state"])
        opt.load_state_dict(ck["optimizer"])
        metrics = list(ck["metrics"])
        stop = StopState.from_dict(ck)
        start_epoch = ck["epoch"] + 1
        if stop.stopped == "patience":
            start_epoch = cfg.epochs  # that run already ended by early stopping; nothing left to do
    write_json(out / "config.json", {"config": to_dict(cfg), "data": data_record, "toolkit_version": __version__})
    return _Run(cfg, data, data_record, out, model, opt, params, metrics, stop, start_epoch)


def _run_epochs(run: _Run, on_plan, on_step, on_epoch) -> TrainResult:
    torch = require("torch", "detector")
    cfg, data, model = run.cfg, run.data, run.model
    train_images = sorted(data.train.images, key=lambda im: im.id)
    cache = ImageCache(cfg.model.image_max_side, encoding=cfg.model.input_encoding)
    val_cache = ImageCache(cfg.model.image_max_side, encoding=cfg.model.input_encoding)
    canvas = tuple(
        max(c) for c in zip(*[canvas_size(im.width, im.height, cfg.model.image_max_side)[1:] for im in train_images])
    )
    iters = steps_per_epoch(len(train_images), cfg.batch_size, cfg.min_steps_per_epoch)
    if on_plan is not None:
        on_plan(
            Plan(
                cfg.epochs,
                run.start_epoch,
                iters,
                cfg.batch_size,
                len(train_images),
                len(data.val_images),
                1,
                "cpu" if not next(model.parameters()).is_cuda else "cuda",
                torch.get_num_threads(),
                cfg.patience,
            )
        )
    t_run = time.perf_counter()
    for epoch in range(run.start_epoch, cfg.epochs):
        rng, order = epoch_order(cfg.seed, epoch, len(train_images), iters * cfg.batch_size)
        torch.manual_seed(cfg.seed * 100_003 + epoch)
        t0 = time.perf_counter()
        sums, lr = _train_epoch(run, epoch, iters, order, rng, train_images, cache, canvas, on_step)
        train_seconds = time.perf_counter() - t0
        t1 = time.perf_counter()
        scores, n_results = _validate(model, cfg, data, val_cache)
        val_seconds = time.perf_counter() - t1
        improved = run.stop.update(epoch + 1, scores.ap50, cfg)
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
        run.metrics.append(record)
        payload = {
            "config": to_dict(cfg),
            "data": run.data_record,
            "model_state": model.trainable_state(),
            "optimizer": run.opt.state_dict(),
            "epoch": epoch,
            **run.stop.to_dict(),
            "metrics": run.metrics,
        }
        if improved:
            save_checkpoint(run.out / "best.pt", payload)
        save_checkpoint(run.out / "last.pt", payload)
        write_metrics(run.out, to_dict(cfg), data, run.data_record, run.metrics, run.stop)
        if on_epoch is not None:
            on_epoch(record)
        if run.stop.stopped == "patience":
            break
    write_metrics(run.out, to_dict(cfg), data, run.data_record, run.metrics, run.stop)
    stop = run.stop
    return TrainResult(
        run.out,
        stop.best_epoch,
        stop.best_ap50,
        len(run.metrics),
        stop.stopped,
        time.perf_counter() - t_run,
        run.metrics,
    )


def _train_epoch(run: _Run, epoch, iters, order, rng, train_images, cache, canvas, on_step):
    """One epoch of optimiser steps; returns the summed losses and the last learning rate."""
    torch = require("torch", "detector")
    from pointglip_data.detector.losses import detection_loss

    cfg, model, opt = run.cfg, run.model, run.opt
    total_steps = cfg.epochs * iters
    model.train()
    sums = {"total": 0.0, "cls": 0.0, "box": 0.0, "ctr": 0.0}
    lr = cfg.lr
    for it in range(iters):
        step = epoch * iters + it
        lr = lr_at(step, total_steps, cfg)
        for group in opt.param_groups:
            group["lr"] = lr
        idx = order[it * cfg.batch_size : (it + 1) * cfg.batch_size]
        images, targets, encoded = _batch(
            cfg, run.data, [train_images[i] for i in idx], cache, canvas, rng, model.text_encoder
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
        torch.nn.utils.clip_grad_norm_(run.params, cfg.grad_clip)
        opt.step()
        for k in sums:
            sums[k] += float(losses[k].detach())
        if on_step is not None:
            on_step({"epoch": epoch + 1, "step": it + 1, "steps": iters, "loss": float(losses["total"].detach())})
    return sums, lr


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


def write_metrics(
    out: Path,
    config: dict,
    data: TrainData,
    data_record: dict,
    metrics: list,
    stop: StopState,
    *,
    model: str = "builtin",
) -> None:
    """metrics.json of a run folder (schema `train_metrics`), written atomically."""
    doc = {
        "format": METRICS_FORMAT,
        "format_version": 1,
        "toolkit_version": __version__,
        "model": model,
        "config": config,
        "data": data_record,
        "classes": list(data.class_names),
        "train_images": len(data.train.images),
        "val_images": len(data.val_images),
        "best_epoch": stop.best_epoch,
        "best_val_ap50": stop.best_ap50,
        "stopped": stop.stopped,
        "epochs": metrics,
    }
    validate(doc, "train_metrics")
    write_json(out / "metrics.json", doc)


def read_metrics(run_dir: str | Path) -> dict[str, Any]:
    """The `metrics.json` of a run folder."""
    return read_json(Path(run_dir) / "metrics.json", error=OutputError, what="training metrics")
