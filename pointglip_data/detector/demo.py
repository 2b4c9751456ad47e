"""`pointglip demo`: every stage once, on a fresh synthetic dataset, ending with the evaluation table.

synth -> convert (reduced scale) -> fewshot (K-shot, instances) -> train -> detect (plus both baselines) ->
evaluate -> report. Each stage is the library function its command calls; the folders are those a user would make:

    OUT/data/ (synth)  OUT/converted/ (convert)  OUT/splits/ (fewshot)  OUT/run/ (train)
    OUT/dets.json, OUT/baselines/*.json (detect)  OUT/report/ (evaluate: report.json, report.md, plots)
    OUT/demo.json (settings, per-stage seconds, the scores of the detector and the baselines)
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from pointglip_data import __version__
from pointglip_data.detector.config import ModelConfig, TrainConfig, to_dict
from pointglip_data.errors import OutputError
from pointglip_data.io.jsonio import write_json

STAGE_FOLDERS = ("data", "converted", "splits", "run", "baselines", "report")
STAGE_FILES = ("dets.json", "demo.json")


SHORT_RUN_EPOCHS = 5  # below this the table gets a note that the scores say nothing about the detector


@dataclass(frozen=True)
class DemoConfig:
    """Sizes of every stage; the default finishes in a few minutes on two cores, `tiny()` in about a minute."""

    seed: int = 0
    scenes: int = 6
    samples_per_scene: int = 8
    objects_per_scene: int = 60
    scale: float = 0.25
    classes: str = "detection"
    shots: int = 10
    score_thr: float = 0.05
    train: TrainConfig = field(default_factory=lambda: TrainConfig(epochs=20, val_max_images=100))

    @classmethod
    def tiny(cls, *, seed: int = 0, shots: int = 10) -> DemoConfig:
        train = TrainConfig(
            model=ModelConfig(image_max_side=160),
            epochs=2,
            batch_size=8,
            min_steps_per_epoch=4,
            warmup_iters=4,
            val_max_images=12,
            seed=seed,
            threads=1,
        )
        return cls(seed=seed, scenes=2, samples_per_scene=2, objects_per_scene=30, shots=shots, train=train)

    def with_epochs(self, epochs: int) -> DemoConfig:
        return replace(self, train=replace(self.train, epochs=epochs))


@dataclass(frozen=True)
class DemoOutcome:
    """What the demo produced: `summary` (as demo.json holds it) and `table`, the evaluation table to print."""

    summary: dict[str, Any]
    table: Any


def run_demo(
    cfg: DemoConfig,
    out: str | Path,
    *,
    overwrite: bool = False,
    log: Callable[[str], None] | None = None,
    show_progress: bool = False,
) -> DemoOutcome:
    """Run the pipeline into `out` (which must be empty of an earlier demo unless `overwrite`)."""
    from pointglip_data.convert import ConvertConfig, convert_dataset
    from pointglip_data.detector.data import load_coco
    from pointglip_data.detector.infer import BuiltinBackend, DetectSettings, detect, open_backend
    from pointglip_data.evaluate import evaluate
    from pointglip_data.evaluate.writer import write_report
    from pointglip_data.fewshot import FewshotConfig, make_splits, write_splits
    from pointglip_data.synth import SynthConfig, generate

    say = log or (lambda _msg: None)
    out = Path(out)
    _prepare(out, overwrite)
    cfg = replace(cfg, train=replace(cfg.train, seed=cfg.seed))
    seconds: dict[str, float] = {}

    def stage(name: str):
        seconds[name] = time.perf_counter()
        say(f"demo: {name}")

    def done(name: str) -> None:
        seconds[name] = round(time.perf_counter() - seconds[name], 2)

    stage("synth")
    synth_cfg = SynthConfig(
        scenes=cfg.scenes,
        samples_per_scene=cfg.samples_per_scene,
        seed=cfg.seed,
        objects_per_scene=cfg.objects_per_scene,
        sweeps=False,
        camera_images=False,
    )
    generate(synth_cfg, out / "data")
    done("synth")

    stage("convert")
    convert_cfg = ConvertConfig(scale=cfg.scale, classes=cfg.classes, seed=cfg.seed)
    convert_dataset(out / "data", synth_cfg.version, out / "converted", convert_cfg)
    done("convert")
    coco_train, coco_val = out / "converted" / "coco_train.json", out / "converted" / "coco_val.json"

    stage("fewshot")
    fewshot_cfg = FewshotConfig(protocol="instances", shots=(cfg.shots,), seeds=(cfg.seed,), skip_empty_classes=True)
    splits = make_splits(coco_train, fewshot_cfg)
    write_splits(splits, out / "splits")
    split_path = out / "splits" / splits.splits[0].file_name
    done("fewshot")

    stage("train")
    from pointglip_data.cli.detector import run_training

    result = run_training(
        cfg.train, split_path, coco_val, out / "converted", out / "run", show_progress=show_progress, quiet=log is None
    )
    done("train")

    stage("detect")
    val = load_coco(coco_val, out / "converted")
    settings = DetectSettings(score_thr=cfg.score_thr)
    model = BuiltinBackend.from_checkpoint(out / "run" / "best.pt")
    names = list(model.class_names)
    by_name = val.category_id_by_name()
    category_ids = [by_name[n] for n in names]
    runs = {"detector": (model, out / "dets.json")}
    for name in ("depth-blob", "random-boxes"):
        runs[name] = (open_backend(name, seed=cfg.seed, train_json=str(split_path)), out / "baselines" / f"{name}.json")
    results = {}
    for key, (backend, path) in runs.items():
        results[key] = detect(backend, val.images, names, category_ids, settings)
        write_json(path, results[key], indent=False)
    done("detect")

    stage("evaluate")
    # Scored on the classes the detector was trained on (a tiny split may lack some of the file's classes).
    reports = {key: evaluate(coco_val, res, allow_empty=True, categories=category_ids) for key, res in results.items()}
    files = write_report(reports["detector"], out / "report")
    done("evaluate")

    scores = {
        key: {"AP": r.stats[0], "AP50": r.stats[1], "AP75": r.stats[2], "detections": r.num_detections}
        for key, r in reports.items()
    }
    summary = {
        "format": "pointglip-demo",
        "toolkit_version": __version__,
        "out": str(out),
        "settings": {
            "seed": cfg.seed,
            "scenes": cfg.scenes,
            "samples_per_scene": cfg.samples_per_scene,
            "objects_per_scene": cfg.objects_per_scene,
            "scale": cfg.scale,
            "classes": cfg.classes,
            "shots": cfg.shots,
            "train": to_dict(cfg.train),
        },
        "split": str(split_path),
        "train_images": len(splits.splits[0].coco["images"]),
        "val_images": len(val.images),
        "best_epoch": result.best_epoch,
        "epochs_run": result.epochs_run,
        "stopped": result.stopped,
        "seconds": seconds,
        "scores": scores,
        "report": str(files.json),
        "per_class": [
            {"name": c.name, "gt": c.num_ground_truth, "AP": c.ap, "AP50": c.ap50, "AP75": c.ap75}
            for c in reports["detector"].categories
        ],
    }
    write_json(out / "demo.json", summary)
    return DemoOutcome(summary, evaluation_table(summary))


def _prepare(out: Path, overwrite: bool) -> None:
    existing = [n for n in STAGE_FOLDERS + STAGE_FILES if (out / n).exists()]
    if existing and not overwrite:
        raise OutputError(f"{out}: holds an earlier demo ({', '.join(existing)}); pass --overwrite to start over")
    for name in existing:
        path = out / name
        shutil.rmtree(path) if path.is_dir() else path.unlink()


def evaluation_table(summary: dict[str, Any]):
    """A rich table: AP, AP50, AP75 of the detector and both baselines, then the detector's AP per class."""
    from rich.console import Group

    from pointglip_data.cli.console import make_table

    def metric(v: float) -> str:
        return "-" if v < 0 else f"{v:.4f}"

    s = summary["settings"]
    head = make_table(
        f"demo: {s['shots']}-shot split ({summary['train_images']} images), {summary['val_images']} val images, "
        f"best epoch {summary['best_epoch']} of {summary['epochs_run']}",
        ["model", "AP", "AP50", "AP75", "detections"],
        [
            [k, metric(v["AP"]), metric(v["AP50"]), metric(v["AP75"]), v["detections"]]
            for k, v in summary["scores"].items()
        ],
    )
    per_class = make_table(
        "detector per class (val)",
        ["class", "gt", "AP", "AP50", "AP75"],
        [[c["name"], c["gt"], metric(c["AP"]), metric(c["AP50"]), metric(c["AP75"])] for c in summary["per_class"]],
    )
    lines = [head, per_class, f"report: {summary['report']}"]
    if s["train"]["epochs"] < SHORT_RUN_EPOCHS:
        lines.append(
            f"note: {s['train']['epochs']} epochs check the chain, they do not train a useful detector "
            "(the full demo and docs/benchmarks.md do)"
        )
    return Group(*lines)
