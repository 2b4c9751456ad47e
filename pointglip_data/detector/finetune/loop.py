"""The fine-tuning loop of a Hugging Face Grounding DINO, on the built-in detector's shared pieces (`detector.train`:
plan, epoch order, early stopping, run-folder checks, metrics).

Run folder: `config.json`, `metrics.json` (the train_metrics schema), `best/` (best validation AP50) and `last/`
(every epoch; with `training_state.pt`, the resume point), both HF folders. Deterministic on CPU: the data order
and augmentation of epoch e come from `numpy.random.default_rng([seed, e])` and dropout from
`torch.manual_seed(seed * 100_003 + e)`, so a resumed run repeats an uninterrupted one bit for bit.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from pointglip_data import __version__
from pointglip_data.detector.finetune import inputs as fin
from pointglip_data.detector.finetune.config import RESUMABLE, FinetuneConfig, finetune_config_from_dict, to_dict
from pointglip_data.detector.finetune.distributed import Dist, close, init_distributed, shard
from pointglip_data.detector.train import (
    Plan,
    StopState,
    TrainData,
    TrainResult,
    check_run_folder,
    epoch_order,
    prepare_data,
    resolve_encoding,
    steps_per_epoch,
    write_metrics,
)
from pointglip_data.errors import ModelError, OutputError, UsageError, require
from pointglip_data.io.jsonio import write_json

torch = require("torch", "detector")

RUN_ENTRIES = ("config.json", "metrics.json", "best", "last")
STATE_FILE = "training_state.pt"


def lr_factor(step: int, total: int, warmup: int) -> float:
    """Linear warmup from 10 % over `warmup` steps, then cosine decay to 5 % at `total` (the built-in's shape)."""
    import math

    if step < warmup:
        return 0.1 + 0.9 * step / max(1, warmup)
    t = (step - warmup) / max(1, total - warmup)
    return 0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * min(1.0, t)))


def pick_device(cfg: FinetuneConfig, local_rank: int = 0) -> Any:
    """auto: the process's CUDA device when torch sees one, else the CPU."""
    if cfg.device == "cuda" and not torch.cuda.is_available():
        raise UsageError("--device cuda: no CUDA device is visible to torch")
    if cfg.device == "cuda" or (cfg.device == "auto" and torch.cuda.is_available()):
        return torch.device("cuda", local_rank)
    return torch.device("cpu")


def amp_dtype(cfg: FinetuneConfig, device: Any) -> Any:
    """The autocast dtype (None: full precision). auto: bf16 on CUDA devices that support it, else off."""
    mode = cfg.amp
    if mode == "auto":
        mode = "bf16" if device.type == "cuda" and torch.cuda.is_bf16_supported() else "off"
    if mode != "off" and device.type == "cpu" and mode == "fp16":
        raise UsageError("--amp fp16 needs a CUDA device; on the CPU use --amp bf16 or off")
    return {"off": None, "bf16": torch.bfloat16, "fp16": torch.float16}[mode]


class TrainModule(torch.nn.Module):
    """The HF model and the optional prompt offset as one module (what DDP wraps); forward returns the model's
    own loss (transformers' Hungarian matching, token focal loss, L1 + GIoU, auxiliary and encoder terms)."""

    def __init__(self, model: Any, prompt: Any) -> None:
        super().__init__()
        self.hf = model
        self.prompt = prompt

    def forward(self, inputs: dict[str, Any], labels: list[dict[str, Any]]):
        out = self.hf(**inputs, labels=labels)
        return out.loss, out.loss_dict


@dataclass
class _Run:
    """A fine-tuning run ready to train: settings, data, model (and its DDP wrapper), optimiser, resume point."""

    cfg: FinetuneConfig
    dist: Dist
    device: Any
    data: TrainData
    data_record: dict
    out: Path
    model: Any
    processor: Any
    prompt: Any
    module: Any
    trained: Any  # `module`, or its DDP wrapper
    opt: Any
    scaler: Any
    dtype: Any
    names: tuple[str, ...]
    max_len: int
    metrics: list
    stop: StopState
    start_epoch: int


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
) -> TrainResult:
    """Fine-tune the HF model of `cfg.weights` on a COCO split with early stopping on validation AP50.

    Under torchrun every process calls this (same arguments); only rank 0 validates, writes and calls back.
    """
    from pointglip_data.detector.config import default_train_threads

    threads = torch.get_num_threads()
    cfg.validate()
    dist = init_distributed(pick_device(cfg).type == "cuda")
    try:
        torch.set_num_threads(cfg.threads or default_train_threads(dist.world))
        run = _setup(cfg, dist, train_json, val_json, images_root, out_dir, val_images_root, resume, overwrite)
        return _run_epochs(run, on_plan, on_step, on_epoch)
    finally:
        torch.set_num_threads(threads)
        close(dist)


def _setup(cfg, dist, train_json, val_json, images_root, out_dir, val_images_root, resume, overwrite) -> _Run:
    """Check data, weights, caption and run folder before anything is written; build model, optimiser, scaler."""
    from pointglip_data.detector.finetune.model import (
        PromptOffset,
        load_grounding_dino,
        load_prompt_offset,
        param_groups,
        set_trainable,
    )

    device = pick_device(cfg, dist.local_rank)
    if device.type == "cuda":
        torch.backends.cuda.matmul.allow_tf32 = cfg.tf32
        torch.backends.cudnn.allow_tf32 = cfg.tf32
    data = prepare_data(cfg, train_json, val_json, images_root, val_images_root)
    spec = SimpleNamespace(model=SimpleNamespace(input_encoding=cfg.input_encoding), image_field=cfg.image_field)
    cfg = replace(cfg, input_encoding=resolve_encoding(spec, data))
    shard(cfg.batch_size, dist)  # refuse an uneven split before anything is loaded
    out = Path(out_dir)
    data_record = {
        "train": str(Path(train_json).resolve()),
        "val": str(Path(val_json).resolve()),
        "images": str(Path(images_root).resolve()) if images_root else None,
        "weights": str(Path(cfg.weights).resolve()),
    }
    model, processor, _ = load_grounding_dino(cfg.weights, "cpu")
    max_len = int(model.config.max_text_len)
    names = tuple(data.class_names)
    fin.check_caption(fin.encode_caption(processor.tokenizer, names, max_len), max_len)
    state = check_run_folder(
        out,
        RUN_ENTRIES,
        resume=resume,
        overwrite=overwrite,
        resume_point=f"last/{STATE_FILE}",
        load_resume_point=lambda: _load_state(out / "last" / STATE_FILE),
        config=to_dict(cfg),
        resumable=RESUMABLE,
        data_record=data_record,
        may_delete=dist.main,
    )
    dist.barrier()  # rank 0 has cleared an --overwrite folder
    if state is not None:  # weights (and the prompt offset) come from last/, the rest from its training state
        model, processor, _ = load_grounding_dino(out / "last", "cpu")
    model.config.auxiliary_loss = cfg.aux_loss
    prompt = None
    if cfg.tune == "prompt":
        prompt = load_prompt_offset(out / "last", model) if state is not None else None
        if prompt is None:
            n_tokens = fin.encode_caption(processor.tokenizer, names, max_len).input_ids.shape[1]
            prompt = PromptOffset(n_tokens, model.config.d_model, names).attach(model)
    set_trainable(model, cfg.freeze, cfg.tune)
    module = TrainModule(model, prompt).to(device)
    opt = torch.optim.AdamW(param_groups(model, prompt, cfg), lr=cfg.lr, weight_decay=cfg.weight_decay)
    dtype = amp_dtype(cfg, device)
    scaler = torch.amp.GradScaler(device.type, enabled=dtype == torch.float16)
    metrics, stop, start_epoch = [], StopState(), 0
    if state is not None:
        opt.load_state_dict(state["optimizer"])
        if state.get("scaler"):
            scaler.load_state_dict(state["scaler"])
        metrics, stop, start_epoch = list(state["metrics"]), StopState.from_dict(state), state["epoch"] + 1
        if stop.stopped == "patience":
            start_epoch = cfg.epochs  # that run already ended by early stopping
    trained = module
    if dist.world > 1:
        trained = torch.nn.parallel.DistributedDataParallel(
            module, device_ids=[device.index] if device.type == "cuda" else None, find_unused_parameters=True
        )
    if dist.main:
        write_json(out / "config.json", {"config": to_dict(cfg), "data": data_record, "toolkit_version": __version__})
    return _Run(
        cfg,
        dist,
        device,
        data,
        data_record,
        out,
        model,
        processor,
        prompt,
        module,
        trained,
        opt,
        scaler,
        dtype,
        names,
        max_len,
        metrics,
        stop,
        start_epoch,
    )


def _load_state(path: Path) -> dict:
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - torch raises several types for corrupt files
        raise OutputError(f"{path}: cannot read the training state ({type(exc).__name__})") from None
    return {**state, "config": to_dict(finetune_config_from_dict(state["config"]))}


def _run_epochs(run: _Run, on_plan, on_step, on_epoch) -> TrainResult:
    cfg, dist = run.cfg, run.dist
    train_images = sorted(run.data.train.images, key=lambda im: im.id)
    cache = fin.InputCache("rendering" if cfg.image_field == "camera_file_name" else cfg.input_encoding)
    per_step = cfg.batch_size * cfg.accumulate
    iters = steps_per_epoch(len(train_images), per_step, cfg.min_steps_per_epoch)
    if on_plan is not None and dist.main:
        on_plan(
            Plan(
                cfg.epochs,
                run.start_epoch,
                iters,
                per_step,
                len(train_images),
                len(run.data.val_images),
                dist.world,
                str(run.device),
                torch.get_num_threads(),
                cfg.patience,
            )
        )
    t_run = time.perf_counter()
    for epoch in range(run.start_epoch, cfg.epochs):
        rng, order = epoch_order(cfg.seed, epoch, len(train_images), iters * per_step)
        torch.manual_seed(cfg.seed * 100_003 + epoch + 7_919 * dist.rank)
        run.module.train()
        t0 = time.perf_counter()
        sums = {"loss": 0.0, "loss_cls": 0.0, "loss_box": 0.0, "loss_giou": 0.0}
        for it in range(iters):
            for group in run.opt.param_groups:
                group["lr"] = group["base_lr"] * lr_factor(epoch * iters + it, cfg.epochs * iters, cfg.warmup_iters)
            starts = [(it * cfg.accumulate + k) * cfg.batch_size for k in range(cfg.accumulate)]
            chunks = [[train_images[i] for i in order[s : s + cfg.batch_size]] for s in starts]
            parts = _train_step(run, chunks, rng, cache, epoch, it)
            for k in sums:
                sums[k] += parts[k]
            if on_step is not None and dist.main:
                on_step({"epoch": epoch + 1, "step": it + 1, "steps": iters, "loss": parts["loss"]})
        train_seconds = time.perf_counter() - t0
        t1 = time.perf_counter()
        scores = _validate(run) if dist.main else None
        (ap, ap50, ap75), n_results = dist.broadcast(scores)
        improved = run.stop.update(epoch + 1, ap50, cfg)
        record = {
            "epoch": epoch + 1,
            "lr": run.opt.param_groups[-1]["lr"],  # the head's (or the prompt offset's) learning rate
            **{k: v / iters for k, v in sums.items()},
            "val_ap": ap,
            "val_ap50": ap50,
            "val_ap75": ap75,
            "val_detections": n_results,
            "train_seconds": round(train_seconds, 3),
            "val_seconds": round(time.perf_counter() - t1, 3),
            "best": improved,
        }
        if run.device.type == "cuda":  # this process's peak, for the memory column of the experiments
            record["gpu_memory_mb"] = round(torch.cuda.max_memory_allocated(run.device) / 2**20, 1)
        run.metrics.append(record)
        if dist.main:
            _save(run, epoch, ap50, improved)
            write_metrics(run.out, to_dict(cfg), run.data, run.data_record, run.metrics, run.stop, model=cfg.model)
            if on_epoch is not None:
                on_epoch(record)
        dist.barrier()
        if run.stop.stopped == "patience":
            break
    if dist.main:
        write_metrics(run.out, to_dict(cfg), run.data, run.data_record, run.metrics, run.stop, model=cfg.model)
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


def _train_step(run: _Run, chunks: list[list], rng: np.random.Generator, cache: Any, epoch: int, it: int) -> dict:
    """One optimiser step over `chunks` (the global forward passes of the step; this process runs its slice of
    each): scaled losses backward, gradients clipped, AdamW (through the fp16 scaler when on). Returns the step's
    loss parts (summed over the processes)."""
    cfg, dist, data = run.cfg, run.dist, run.data
    part = shard(cfg.batch_size, dist)
    augs = [fin.draw_augment(rng, len(chunk), len(run.names), cfg) for chunk in chunks]
    # transformers normalises each pass's loss by that pass's box count; weight the passes so the step's loss is
    # (sum of all terms) / (boxes of the whole step), as one pass over the global batch gives.
    counts = [[_n_boxes(data, im, aug.flips[j]) for j, im in enumerate(chunk)] for chunk, aug in zip(chunks, augs)]
    n_step = max(1, sum(sum(c) for c in counts))
    run.opt.zero_grad(set_to_none=True)
    out = {"loss": 0.0, "loss_cls": 0.0, "loss_box": 0.0, "loss_giou": 0.0}
    for k, (chunk, aug) in enumerate(zip(chunks, augs)):
        encoded = fin.encode_caption(run.processor.tokenizer, [run.names[i] for i in aug.class_order], run.max_len)
        mine = chunk[part]
        inputs, labels = fin.make_batch(
            run.processor,
            encoded,
            mine,
            [data.train.boxes[im.id] for im in mine],
            cache,
            data.train_labels,
            aug,
            aug.flips[part],
        )
        inputs = {n: v.to(run.device) for n, v in inputs.items()}
        labels = [{n: v.to(run.device) for n, v in lab.items()} for lab in labels]
        weight = max(1, sum(counts[k][part])) * dist.world / n_step
        last = k == len(chunks) - 1
        with run.trained.no_sync() if dist.world > 1 and not last else _Nothing():
            with torch.autocast(run.device.type, dtype=run.dtype or torch.float32, enabled=run.dtype is not None):
                loss, parts = run.trained(inputs, labels)
            if not torch.isfinite(loss):
                raise ModelError(
                    f"training diverged at epoch {epoch + 1}, step {it + 1} (loss {float(loss)}); lower --lr"
                )
            run.scaler.scale(loss * weight).backward()
        share = weight / dist.world
        out["loss"] += float(loss.detach()) * share
        out["loss_cls"] += float(parts["loss_ce"].detach()) * share
        out["loss_box"] += float(parts["loss_bbox"].detach()) * share
        out["loss_giou"] += float(parts["loss_giou"].detach()) * share
    if dist.world > 1:  # the step's loss over every process, as one process on the global batch logs it
        total = torch.tensor([out[k] for k in out], dtype=torch.float64, device=run.device)
        torch.distributed.all_reduce(total)
        out = dict(zip(out, total.tolist()))
    run.scaler.unscale_(run.opt)
    torch.nn.utils.clip_grad_norm_([p for g in run.opt.param_groups for p in g["params"]], cfg.grad_clip)
    run.scaler.step(run.opt)
    run.scaler.update()
    return out


class _Nothing:
    def __enter__(self) -> None:
        return None

    def __exit__(self, *exc: object) -> bool:
        return False


def _n_boxes(data: TrainData, image: Any, flip: bool) -> int:
    boxes = data.train.boxes[image.id]
    rank = np.arange(len(data.class_names))
    return len(fin.image_labels(boxes, data.train_labels, rank, image.width, image.height, flip)[0])


def _validate(run: _Run) -> tuple[tuple[float, float, float], int]:
    """Detect on the validation subset through `detect`'s own hf-grounding-dino backend and score it."""
    from pointglip_data.detector.backends.hf_grounding_dino import GroundingDinoBackend
    from pointglip_data.detector.finetune.model import FinetuneRecord
    from pointglip_data.detector.infer import DetectSettings, detect
    from pointglip_data.detector.scoring import score_detections

    run.model.eval()
    names = run.prompt.names if run.prompt is not None else None
    record = FinetuneRecord(run.cfg.input_encoding, run.names, names)
    backend = GroundingDinoBackend.from_model(run.model, run.processor, run.device, record)
    settings = DetectSettings(score_thr=run.cfg.val_score_thr, batch_size=4)
    with torch.no_grad():
        results = detect(backend, run.data.val_images, list(run.names), run.data.val_category_ids, settings)
    s = score_detections(run.data.val_gt, results)
    return (s.ap, s.ap50, s.ap75), len(results)


def _save(run: _Run, epoch: int, ap50: float, improved: bool) -> None:
    """best/ when improved, last/ always (with the training state to resume from)."""
    from pointglip_data.detector.finetune.model import save_folder

    cfg = run.cfg
    record = {
        "model": cfg.model,
        "input_encoding": cfg.input_encoding,
        "classes": list(run.names),
        "epoch": epoch + 1,
        "val_ap50": ap50,
        "config": to_dict(cfg),
        "data": run.data_record,
    }
    state = {
        "config": to_dict(cfg),
        "data": run.data_record,
        "optimizer": run.opt.state_dict(),
        "scaler": run.scaler.state_dict() if run.scaler.is_enabled() else None,
        "epoch": epoch,
        **run.stop.to_dict(),
        "metrics": run.metrics,
    }
    if improved:
        save_folder(run.out / "best", run.model, run.processor, record, run.prompt)
    save_folder(run.out / "last", run.model, run.processor, record, run.prompt, {STATE_FILE: state})
