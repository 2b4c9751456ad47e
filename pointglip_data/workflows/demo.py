"""The demo: every stage once, on a fresh synthetic dataset, ending with the scores of the detector and baselines.

synth -> convert (reduced scale) -> fewshot (K-shot, instances) -> train -> detect (plus both baselines) ->
evaluate -> report, then lift (the detector's val boxes to 3D) -> evaluate3d (the nuScenes detection metric) ->
track (those boxes tracked over the keyframes) scored with the nuScenes tracking metric (evaluate3d --task tracking). Each stage is the library function its command calls; the folders are those a user would make:

    OUT/data/ (synth)  OUT/converted/ (convert)  OUT/splits/ (fewshot)  OUT/run/ (train)
    OUT/dets.json, OUT/baselines/*.json (detect)  OUT/report/ (evaluate: report.json, report.md, plots)
    OUT/boxes3d.json (lift)  OUT/report3d/ (evaluate3d: metrics_summary.json, metrics_details.json, report.md)
    OUT/tracks.json (track)  OUT/report_tracking/ (evaluate3d --task tracking: metrics_summary.json, ...)
    OUT/demo.json (settings, per-stage seconds, the scores of the detector and the baselines)

`run_demo` returns a `DemoResult` (data, no rendering); `pointglip demo` prints it as tables.
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from pointglip_data import __version__
from pointglip_data.detector.config import ModelConfig, TrainConfig, to_dict
from pointglip_data.errors import OutputError, UsageError
from pointglip_data.io.jsonio import write_json

STAGES = ("synth", "convert", "fewshot", "train", "detect", "evaluate", "lift", "evaluate3d", "track")
STAGE_FOLDERS = ("data", "converted", "splits", "run", "baselines", "report", "report3d", "report_tracking")
STAGE_FILES = ("dets.json", "boxes3d.json", "tracks.json", "demo.json")
MODELS = ("detector", "depth-blob", "random-boxes")

SHORT_RUN_EPOCHS = 5  # below this the scores say nothing about the detector, only that the chain works

StepCallback = Callable[[dict[str, Any]], None]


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
    score_threshold: float = 0.05
    train: TrainConfig = field(default_factory=lambda: TrainConfig(epochs=20, val_max_images=100))

    def __post_init__(self) -> None:
        for name in ("scenes", "samples_per_scene", "objects_per_scene", "shots"):
            if getattr(self, name) < 1:
                raise UsageError(f"demo setting '{name}' must be at least 1, got {getattr(self, name)}")
        if not 0.0 < self.scale <= 1.0:
            raise UsageError(f"demo setting 'scale' must be in (0, 1], got {self.scale}")
        if not 0.0 <= self.score_threshold < 1.0:
            raise UsageError(f"demo setting 'score_threshold' must be in [0, 1), got {self.score_threshold}")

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

    def to_dict(self) -> dict[str, Any]:
        return {
            "seed": self.seed,
            "scenes": self.scenes,
            "samples_per_scene": self.samples_per_scene,
            "objects_per_scene": self.objects_per_scene,
            "scale": self.scale,
            "classes": self.classes,
            "shots": self.shots,
            "score_threshold": self.score_threshold,
            "train": to_dict(self.train),
        }


@dataclass(frozen=True)
class ModelScores:
    """COCO AP, AP50, AP75 (-1 where undefined) and the number of detections of one model on the val images."""

    model: str
    ap: float
    ap50: float
    ap75: float
    detections: int


@dataclass(frozen=True)
class ClassScores:
    """The detector's AP, AP50, AP75 on one class, with the number of ground-truth boxes."""

    name: str
    gt: int
    ap: float
    ap50: float
    ap75: float


@dataclass(frozen=True)
class Scores3D:
    """The detector's val detections lifted to 3D (`lift`) and scored with the nuScenes detection metric."""

    mean_ap: float
    nds: float
    tp_errors: dict[str, float]  # trans_err, scale_err, orient_err, vel_err, attr_err
    per_class_ap: dict[str, float]  # mean AP over the 0.5 / 1 / 2 / 4 m thresholds
    gt_per_class: dict[str, int]  # ground-truth boxes per class after the devkit's filters
    boxes: int  # boxes in the results file
    results: Path
    report: Path  # metrics_summary.json

    def to_dict(self) -> dict[str, Any]:
        return {
            "mAP": self.mean_ap,
            "NDS": self.nds,
            "tp_errors": dict(self.tp_errors),
            "per_class_AP": dict(self.per_class_ap),
            "gt_per_class": dict(self.gt_per_class),
            "boxes": self.boxes,
            "results": str(self.results),
            "report": str(self.report),
        }


@dataclass(frozen=True)
class ScoresTracking:
    """The lifted val boxes tracked (`track`) and scored with the nuScenes tracking metric."""

    amota: float
    amotp: float
    mota: float
    ids: float
    boxes: int  # tracked boxes written
    tracks: int
    report: Path  # metrics_summary.json

    def to_dict(self) -> dict[str, Any]:
        return {
            "AMOTA": self.amota,
            "AMOTP": self.amotp,
            "MOTA": self.mota,
            "IDS": self.ids,
            "boxes": self.boxes,
            "tracks": self.tracks,
            "report": str(self.report),
        }


@dataclass(frozen=True)
class DemoResult:
    """What the demo produced; `to_dict()` is demo.json."""

    config: DemoConfig
    out: Path
    split: Path
    train_images: int
    val_images: int
    best_epoch: int
    epochs_run: int
    stopped: str
    seconds: dict[str, float]
    scores: tuple[ModelScores, ...]
    per_class: tuple[ClassScores, ...]
    report: Path
    scores3d: Scores3D | None = None
    tracking: ScoresTracking | None = None

    @property
    def short_run(self) -> bool:
        """True when too few epochs ran for the scores to say anything about the detector."""
        return self.config.train.epochs < SHORT_RUN_EPOCHS

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": "pointglip-demo",
            "toolkit_version": __version__,
            "out": str(self.out),
            "settings": self.config.to_dict(),
            "split": str(self.split),
            "train_images": self.train_images,
            "val_images": self.val_images,
            "best_epoch": self.best_epoch,
            "epochs_run": self.epochs_run,
            "stopped": self.stopped,
            "seconds": dict(self.seconds),
            "scores": {
                s.model: {"AP": s.ap, "AP50": s.ap50, "AP75": s.ap75, "detections": s.detections} for s in self.scores
            },
            "report": str(self.report),
            "per_class": [
                {"name": c.name, "gt": c.gt, "AP": c.ap, "AP50": c.ap50, "AP75": c.ap75} for c in self.per_class
            ],
            "scores3d": self.scores3d.to_dict() if self.scores3d is not None else None,
            "tracking": self.tracking.to_dict() if self.tracking is not None else None,
        }


def run_demo(
    cfg: DemoConfig,
    out: str | Path,
    *,
    overwrite: bool = False,
    on_stage: Callable[[str], None] | None = None,
    on_step: StepCallback | None = None,
    on_epoch: StepCallback | None = None,
) -> DemoResult:
    """Run the pipeline into `out` (which must hold no earlier demo unless `overwrite`) and write OUT/demo.json.

    `on_stage(name)` is called as each of `STAGES` starts; `on_step` / `on_epoch` are training's callbacks
    (see `detector.train.train`).
    """
    from pointglip_data.convert import ConvertConfig, convert_dataset
    from pointglip_data.detector.data import load_coco
    from pointglip_data.detector.infer import BuiltinBackend, DetectSettings, detect, open_backend
    from pointglip_data.detector.train import train as train_detector
    from pointglip_data.evaluate import evaluate
    from pointglip_data.evaluate.provenance import write_provenance
    from pointglip_data.evaluate.writer import write_report
    from pointglip_data.evaluate3d import evaluate3d
    from pointglip_data.evaluate3d.report import write_report as write_report3d
    from pointglip_data.evaluate3d.tracking import evaluate_tracking
    from pointglip_data.evaluate3d.tracking_report import write_tracking_report
    from pointglip_data.fewshot import FewshotConfig, make_splits, write_splits
    from pointglip_data.lift import lift_dataset
    from pointglip_data.synth import SynthConfig, generate
    from pointglip_data.track import track_dataset

    say = on_stage or (lambda _name: None)
    out = Path(out)
    _prepare(out, overwrite)
    cfg = replace(cfg, train=replace(cfg.train, seed=cfg.seed))
    started: dict[str, float] = {}
    seconds: dict[str, float] = {}

    def stage(name: str) -> None:
        started[name] = time.perf_counter()
        say(name)

    def done(name: str) -> None:
        seconds[name] = round(time.perf_counter() - started[name], 2)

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
    trained = train_detector(
        cfg.train, split_path, coco_val, out / "converted", out / "run", on_step=on_step, on_epoch=on_epoch
    )
    done("train")

    stage("detect")
    val = load_coco(coco_val, out / "converted")
    settings = DetectSettings(score_thr=cfg.score_threshold)
    model = BuiltinBackend.from_checkpoint(out / "run" / "best.pt")
    names = list(model.class_names)
    by_name = val.category_id_by_name()
    category_ids = [by_name[n] for n in names]
    runs: dict[str, tuple[Any, Path]] = {"detector": (model, out / "dets.json")}
    for name in MODELS[1:]:
        runs[name] = (open_backend(name, seed=cfg.seed, train_json=str(split_path)), out / "baselines" / f"{name}.json")
    for key, (backend, path) in runs.items():
        results = detect(backend, val.images, names, category_ids, settings)
        write_json(path, results, indent=False)
        write_provenance(  # as `pointglip detect` does: evaluate's report then says what made each results file
            path,
            backend="builtin" if key == "detector" else key,
            classes=list(zip(names, category_ids)),
            num_detections=len(results),
            images=coco_val,
            num_images=len(val.images),
            checkpoint=out / "run" / "best.pt" if key == "detector" else None,
            settings={**asdict(settings), "image_field": "file_name", "seed": cfg.seed},
        )
    done("detect")

    stage("evaluate")
    # Scored on the classes the detector was trained on (`evaluate --prompted-only`: a tiny split may lack some of
    # the file's classes), from the files, as the step-by-step commands score them.
    reports = {
        key: evaluate(coco_val, path, allow_empty=True, categories=category_ids) for key, (_, path) in runs.items()
    }
    files = write_report(reports["detector"], out / "report")
    done("evaluate")

    stage("lift")
    lifted = lift_dataset(
        out / "data", synth_cfg.version, out / "converted", out / "dets.json", out / "boxes3d.json", split="val"
    )
    done("lift")

    stage("evaluate3d")
    ev3d = evaluate3d(out / "data", synth_cfg.version, out / "boxes3d.json", "synth_val")
    files3d = write_report3d(ev3d, out / "report3d")
    summary3d = ev3d.summary()
    scores3d = Scores3D(
        mean_ap=summary3d["mean_ap"],
        nds=summary3d["nd_score"],
        tp_errors=dict(summary3d["tp_errors"]),
        per_class_ap=dict(summary3d["mean_dist_aps"]),
        gt_per_class=dict(ev3d.gt_per_class),
        boxes=lifted["boxes"],
        results=out / "boxes3d.json",
        report=files3d.summary,
    )
    done("evaluate3d")

    stage("track")
    tracked = track_dataset(
        out / "data", synth_cfg.version, out / "boxes3d.json", out / "tracks.json", split="synth_val"
    )
    ev_trk = evaluate_tracking(out / "data", synth_cfg.version, out / "tracks.json", "synth_val")
    files_trk = write_tracking_report(ev_trk, out / "report_tracking", plots=False)
    scores_trk = ScoresTracking(
        amota=ev_trk.overall("amota"),
        amotp=ev_trk.overall("amotp"),
        mota=ev_trk.overall("mota"),
        ids=ev_trk.overall("ids"),
        boxes=tracked.boxes,
        tracks=tracked.tracks,
        report=files_trk.summary,
    )
    done("track")

    result = DemoResult(
        config=cfg,
        out=out,
        split=split_path,
        train_images=len(splits.splits[0].coco["images"]),
        val_images=len(val.images),
        best_epoch=trained.best_epoch,
        epochs_run=trained.epochs_run,
        stopped=trained.stopped,
        seconds=seconds,
        scores=tuple(
            ModelScores(key, r.stats[0], r.stats[1], r.stats[2], r.num_detections) for key, r in reports.items()
        ),
        per_class=tuple(
            ClassScores(c.name, c.num_ground_truth, c.ap, c.ap50, c.ap75) for c in reports["detector"].categories
        ),
        report=Path(files.json),
        scores3d=scores3d,
        tracking=scores_trk,
    )
    write_json(out / "demo.json", result.to_dict())
    return result


def _prepare(out: Path, overwrite: bool) -> None:
    if out.exists() and not out.is_dir():
        raise OutputError(f"{out}: exists and is not a folder")
    existing = [n for n in STAGE_FOLDERS + STAGE_FILES if (out / n).exists()]
    if existing and not overwrite:
        raise OutputError(f"{out}: holds an earlier demo ({', '.join(existing)}); pass --overwrite to start over")
    for name in existing:
        path = out / name
        shutil.rmtree(path) if path.is_dir() else path.unlink()
