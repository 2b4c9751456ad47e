"""`convert_dataset`: every keyframe of a dataroot to depth maps, COCO files, box tensors and a manifest.

OUT/
  images/CAM/<sample>.png   8-bit rendering, grey or RGB (what detectors read; COCO `file_name`; --renderings png)
  depth/CAM/<sample>.png    16-bit depth, metres x 256 (COCO `depth_file`), rendering settings in a tEXt chunk
  sparse/<sample>.npz       projected points per camera (--format sparse|both; COCO `sparse_file`)
  camera/CAM/<sample>.jpg   the camera image at the output resolution (--camera-images)
  coco_<split>.json, boxes.parquet, boxes2d.parquet, manifest.json
  .work/                    settings and one record per finished keyframe: what makes a rerun resume

Each keyframe job writes its files atomically and its record last; the COCO files, tensors and manifest are
assembled from the records in keyframe order, so an interrupted run, rerun, gives the same bytes as a clean run.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor, ThreadPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from pointglip_data import __version__
from pointglip_data.coco import load_dataset
from pointglip_data.convert.allocator import keep_freed_memory
from pointglip_data.convert.classes import ClassMap, class_map
from pointglip_data.convert.config import ConvertConfig
from pointglip_data.convert.encode import RENDER_KEY, PngRows, encode_depth_pngs
from pointglip_data.convert.kernels import TILE
from pointglip_data.convert.keyframe import CULL_REASONS, DepthBuffers, KeyframeResult, process_keyframe
from pointglip_data.convert.sparse import encode_sparse
from pointglip_data.convert.tensors import BoxTensors, pad_boxes, write_box_tensors, write_boxes2d_table
from pointglip_data.cores import machine_cores
from pointglip_data.errors import DatasetFormatError, OutputError, PointglipError, UsageError
from pointglip_data.io.atomic import atomic_write_bytes, remove_stale_temporaries
from pointglip_data.io.images import read_image
from pointglip_data.io.jsonio import dumps_json, read_json, write_json
from pointglip_data.nuscenes.cameras import choose_cameras
from pointglip_data.nuscenes.reader import NuScenesReader, aggregate_sweeps, open_dataset
from pointglip_data.nuscenes.records import CAMERAS, Keyframe, SensorData
from pointglip_data.nuscenes.splits import SPLITS, scenes_of_split

WORK = ".work"
OUTPUT_FOLDERS = ("images", "depth", "sparse", "camera", WORK)


@dataclass(frozen=True)
class Job:
    """Everything a worker needs for one keyframe (records only: workers never open the tables)."""

    keyframe: Keyframe
    sweeps: list[SensorData]
    split: str
    config: ConvertConfig
    classes: ClassMap
    out: Path
    gt_visibility: dict[tuple[str, str], float] | None  # (camera, annotation token) -> true visible fraction


# ---------------------------------------------------------------------------------------------------- splits
def resolve_splits(reader: NuScenesReader, names: list[str] | None) -> dict[str, list[str]]:
    """split name -> sample tokens, in reader order. Names: nuScenes splits (train, val, test, mini_train,
    mini_val, ...), the synthetic dataset's own (synthetic/splits.json), an import's (the devkit's custom splits in
    VERSION/splits.json, e.g. av2_val), or "all". None picks by dataset."""
    synth_splits = reader.dataroot / "synthetic" / "splits.json"
    if not synth_splits.exists() and (reader.dataroot / reader.version / "splits.json").exists():
        synth_splits = reader.dataroot / reader.version / "splits.json"
    own: dict[str, list[str]] = read_json(synth_splits, error=DatasetFormatError) if synth_splits.exists() else {}
    if names is None:
        if own:
            names = [k for k, v in own.items() if v]
        elif reader.version == "v1.0-mini":
            names = ["mini_train", "mini_val"]
        elif reader.version == "v1.0-trainval":
            names = ["train", "val"]
        elif reader.version == "v1.0-test":
            names = ["test"]
        else:
            names = ["all"]
    out: dict[str, list[str]] = {}
    for name in names:
        if name == "all":
            out[name] = list(reader.sample_tokens)
            continue
        if name in own:
            scenes = own[name]
        elif name in SPLITS:
            scenes = scenes_of_split(name)
        else:
            known = sorted({*own, *SPLITS, "all"})
            raise UsageError(f"unknown split '{name}' (known: {', '.join(known)})")
        out[name] = reader.sample_tokens_of_scenes(scenes)
    seen: dict[str, str] = {}
    for name, tokens in out.items():
        for t in tokens:
            if t in seen:
                raise UsageError(f"splits '{seen[t]}' and '{name}' share sample {t}; pick disjoint splits")
            seen[t] = name
    return out


# ---------------------------------------------------------------------------------------------------- one keyframe
def keyframe_paths(token: str, camera: str) -> dict[str, str]:
    return {
        "file_name": f"images/{camera}/{token}.png",
        "depth_file": f"depth/{camera}/{token}.png",
        "camera_file_name": f"camera/{camera}/{token}.jpg",
        "sparse_file": f"sparse/{token}.npz",
    }


_BUFFERS = DepthBuffers()  # per process: jobs run one at a time in each process
_SECOND_BUFFERS = DepthBuffers()  # a one-process run computes into one while the other's maps are written
_PNG_ROWS = PngRows()


def run_job(job: Job) -> dict[str, Any]:
    """Convert one keyframe: load its sweeps, compute, write its files, then its record (returned too)."""
    return write_job(compute_job(job, _BUFFERS), job)


def compute_job(job: Job, buffers: DepthBuffers) -> KeyframeResult:
    """Load one keyframe's sweeps and compute its maps (in `buffers`) and boxes."""
    kf, config = job.keyframe, job.config
    sweeps = aggregate_sweeps(kf.dataroot, job.sweeps, min_distance=0.0)
    points = sweeps.points.astype(np.float64)
    if config.sweeps > 1:
        points = np.concatenate([points, sweeps.sweep_index[:, None].astype(np.float64)], axis=1)
    return process_keyframe(kf, points, config, job.classes, buffers)


def write_job(result: KeyframeResult, job: Job) -> dict[str, Any]:
    """Write a computed keyframe's files, then its record (returned too): the record last, so that a keyframe
    with a record is whole."""
    files = write_keyframe_files(result, job)
    record = make_record(result, job, files)
    atomic_write_bytes(record_path(job.out, job.keyframe.token), dumps_json(record), fsync=False)
    return record


def write_keyframe_files(result: KeyframeResult, job: Job) -> dict[str, dict[str, str]]:
    config, out, kf = job.config, job.out, job.keyframe
    files: dict[str, dict[str, str]] = {}
    for view in result.views:
        paths = keyframe_paths(kf.token, view.camera)
        entry: dict[str, str] = {}
        if config.writes_png:
            text = {RENDER_KEY: json.dumps(rendering_settings(config), sort_keys=True)}
            rendering = (config.image_mode, config.render_min_depth, config.render_max_depth)
            depth_png, render_png = encode_depth_pngs(
                view.depth_map, text, rendering if config.writes_renderings else None, view.tiles, TILE, _PNG_ROWS
            )
            atomic_write_bytes(out / paths["depth_file"], depth_png, fsync=False)
            entry["depth_file"] = paths["depth_file"]
            if render_png is not None:
                atomic_write_bytes(out / paths["file_name"], render_png, fsync=False)
                entry["file_name"] = paths["file_name"]
        if config.writes_sparse:
            entry["sparse_file"] = paths["sparse_file"]
        if config.camera_images:
            src = kf.path(view.data)
            img = read_image(src)  # None is reported below, without OpenCV's own warning line
            if img is None:
                raise DatasetFormatError(
                    f"{src}: camera image is missing or unreadable (sample {kf.token}, {view.camera})"
                )
            img = cv2.resize(img, (view.width, view.height), interpolation=cv2.INTER_AREA)
            ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 92])
            atomic_write_bytes(out / paths["camera_file_name"], buf.tobytes(), fsync=False)
            entry["camera_file_name"] = paths["camera_file_name"]
        files[view.camera] = entry
    if config.writes_sparse:
        atomic_write_bytes(
            out / "sparse" / f"{kf.token}.npz",
            encode_sparse(result.views, config.size_x, config.size_y, config.splat, rendering_settings(config)),
            fsync=False,
        )
    return files


def rendering_settings(config: ConvertConfig) -> dict[str, Any]:
    """How the 8-bit rendering is made (recorded in depth PNGs and sparse files, for readers that render)."""
    return {
        "image_mode": config.image_mode,
        "render_min_depth": float(config.render_min_depth),
        "render_max_depth": float(config.render_max_depth),
    }


def make_record(result: KeyframeResult, job: Job, files: dict[str, dict[str, str]]) -> dict[str, Any]:
    kf = result.keyframe
    ann = kf.annotations
    images = []
    for view in result.views:
        d = view.data
        images.append(
            {
                "camera": view.camera,
                "width": view.width,
                "height": view.height,
                **files[view.camera],
                "sample_data_token": d.token,
                "timestamp": d.timestamp,
                "cam_intrinsic": view.intrinsic.tolist(),
                "nuscenes_filename": d.filename,
            }
        )
    boxes = []
    for b in result.boxes2d:
        x0, y0, x1, y1 = (float(v) for v in b.xyxy)
        boxes.append(
            {
                "camera": b.camera,
                "bbox": [x0, y0, x1 - x0, y1 - y0],
                "area": (x1 - x0) * (y1 - y0),
                "category_id": b.class_index + 1,
                "sample_annotation_token": ann.tokens[b.annotation],
                "instance_token": ann.instance_tokens[b.annotation],
                "nuscenes_category": ann.category_names[b.annotation],
                "visibility": round(b.visible_fraction, 6),
                "visibility_token": ann.visibility_tokens[b.annotation],
                "num_points": b.num_points,
                "depth": b.depth,
                "center_2d": [float(v) for v in b.center_2d],
                "box3d": [float(v) for v in b.box3d_cam],
            }
        )
    # 3D boxes nearest first, so that truncation to --max-boxes drops the farthest
    order = (
        np.argsort(np.linalg.norm(result.boxes3d[:, :3], axis=1), kind="stable")
        if len(result.boxes3d)
        else np.zeros(0, int)
    )
    boxes3d = result.boxes3d[order]
    boxes2d: dict[str, list[list[float]]] = {cam: [] for cam in kf.cameras}
    for b in sorted(result.boxes2d, key=lambda b: b.depth):
        boxes2d[b.camera].append([*map(float, b.xyxy), float(b.class_index + 1)])
    decisions = []
    if job.gt_visibility is not None:
        for cam, row, kept, frac in result.decisions:
            gt = job.gt_visibility.get((cam, ann.tokens[row]), 0.0)
            decisions.append([cam, ann.tokens[row], kept, frac, gt])
    return {
        "sample_token": kf.token,
        "scene_name": kf.scene_name,
        "split": job.split,
        "status": "done",
        "images": images,
        "annotations": boxes,
        "boxes3d": boxes3d.tolist(),
        "boxes2d": boxes2d,
        "culled": result.culled,
        "decisions": decisions,
    }


def record_path(out: Path, token: str) -> Path:
    return out / WORK / "records" / f"{token}.json"


# ---------------------------------------------------------------------------------------------------- the run
def convert_dataset(
    dataroot: str | os.PathLike[str],
    version: str,
    out: str | os.PathLike[str],
    config: ConvertConfig | None = None,
    *,
    splits: list[str] | None = None,
    workers: int = 1,
    overwrite: bool = False,
    keep_going: bool = False,
    on_keyframe: Callable[[str, str], None] | None = None,
    on_start: Callable[[int, int], None] | None = None,
    write_thread: bool | None = None,
) -> dict[str, Any]:
    """Convert a dataroot; returns the manifest. Reruns resume; `overwrite` starts over.

    on_start(total, already_done) and on_keyframe(token, status) report progress. With one worker, `write_thread`
    writes each keyframe's files in a second thread while the next keyframe is computed (the same bytes); None:
    when the process may run on more than one core.
    """
    config = config or ConvertConfig()
    config.validate()
    reader = open_dataset(dataroot, version)
    split_tokens = resolve_splits(reader, splits)
    classes = class_map(config.classes, reader.category_names)
    out = Path(out)
    settings = {
        "toolkit_version": __version__,
        "dataroot": str(Path(dataroot).resolve()),
        "version": version,
        "splits": {k: len(v) for k, v in split_tokens.items()},
        "config": config.as_dict(),
    }
    cameras = choose_cameras(reader.cameras, config.camera_list)
    prepare_output(out, settings, overwrite)
    gt = load_gt_visibility(reader)
    order = [(name, t) for name, tokens in split_tokens.items() for t in tokens]
    done = _finished_records(out, [t for _, t in order])
    todo = [(name, t) for name, t in order if t not in done]
    if on_start:
        on_start(len(order), len(order) - len(todo))
    failures: dict[str, str] = {}

    def make_job(name: str, token: str) -> Job:
        kf = reader.keyframe(token, cameras)
        return Job(
            kf,
            reader.sweep_chain(kf, config.sweeps),
            name,
            config,
            classes,
            out,
            gt.get(token) if gt is not None else None,
        )

    def finished(token: str, record: dict[str, Any] | None, error: PointglipError | None) -> None:
        if record is not None:
            done[token] = record
        else:
            failures[token] = str(error)
            if not keep_going:
                raise error
        if on_keyframe:
            on_keyframe(token, "done" if record is not None else "failed")

    if write_thread is None:
        write_thread = machine_cores() > 1
    _run_jobs(todo, make_job, finished, workers, write_thread)
    manifest = assemble(out, reader, split_tokens, done, failures, classes, config, settings, cameras)
    return manifest


def _finished_records(out: Path, tokens: list[str]) -> dict[str, dict[str, Any]]:
    """token -> record of each keyframe in `tokens` that an earlier run under `out` finished (status "done")."""
    done: dict[str, dict[str, Any]] = {}
    for token in tokens:
        path = record_path(out, token)
        if path.exists():
            rec = read_json(path, error=OutputError, what="keyframe record")
            if rec.get("status") == "done":
                done[token] = rec
    return done


def _run_jobs(
    todo: list[tuple[str, str]],
    make_job: Callable[[str, str], Job],
    finished: Callable[[str, dict[str, Any] | None, PointglipError | None], None],
    workers: int,
    write_thread: bool = False,
) -> None:
    """Run the (split, token) jobs of `todo`, in order (with `write_thread`, writing each while computing the next)
    or in a pool of `workers` processes (in completion order).

    `finished(token, record, None)` or `finished(token, None, error)` is called for each; if it raises, no further
    job starts (pending pool jobs are cancelled) and the error propagates.
    """
    if workers <= 1:
        keep_freed_memory()
        if write_thread:
            _run_overlapped(todo, make_job, finished)
            return
        for name, token in todo:
            try:
                finished(token, run_job(make_job(name, token)), None)
            except PointglipError as exc:
                finished(token, None, exc)
    else:
        with ProcessPoolExecutor(max_workers=workers, initializer=_worker_init) as pool:
            futures: dict[Future[dict[str, Any]], str] = {}
            try:
                for name, token in todo:
                    try:
                        futures[pool.submit(run_job, make_job(name, token))] = token
                    except PointglipError as exc:  # the keyframe's tables, as one keyframe at a time reports them
                        finished(token, None, exc)
                for fut in as_completed(futures):
                    token = futures[fut]
                    try:
                        finished(token, fut.result(), None)
                    except PointglipError as exc:
                        finished(token, None, exc)
            except BaseException:
                for f in futures:
                    f.cancel()
                raise


def _run_overlapped(
    todo: list[tuple[str, str]],
    make_job: Callable[[str, str], Job],
    finished: Callable[[str, dict[str, Any] | None, PointglipError | None], None],
) -> None:
    """`_run_jobs` in one process that writes keyframe i (encoding, in a thread) while it computes keyframe i + 1.

    The compiled passes and zlib release the GIL, so the two run on two cores. Results alternate between two sets
    of depth buffers: keyframe i + 2 computes into i's only after i's files are written. `finished` is called in
    keyframe order, from this thread; on an error the keyframe being written is finished first (whole, with its
    record), then the error propagates.
    """
    buffers = (_BUFFERS, _SECOND_BUFFERS)
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="convert-write") as writer:
        pending: tuple[str, Future[dict[str, Any]]] | None = None

        def collect() -> None:
            nonlocal pending
            if pending is not None:
                token, fut = pending
                pending = None
                try:
                    record = fut.result()
                except PointglipError as exc:
                    finished(token, None, exc)
                else:
                    finished(token, record, None)

        for i, (name, token) in enumerate(todo):
            try:
                job = make_job(name, token)
                result = compute_job(job, buffers[i % 2])
            except PointglipError as exc:
                collect()
                finished(token, None, exc)
                continue
            collect()
            pending = (token, writer.submit(write_job, result, job))
        collect()


def _worker_init() -> None:
    keep_freed_memory()  # keyframe after keyframe, the same large arrays: reuse their pages
    # Workers already run in parallel; nested BLAS threads would only contend for the same cores.
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    # Ctrl-C reaches the whole process group: the parent reports it once; workers finish their keyframe quietly.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def prepare_output(out: Path, settings: dict[str, Any], overwrite: bool) -> None:
    """Create OUT, or check that it holds a run with the same settings (resume), or clear it (`overwrite`)."""
    settings_path = out / WORK / "settings.json"
    if overwrite:
        for name in OUTPUT_FOLDERS:
            shutil.rmtree(out / name, ignore_errors=True)
        for pattern in ("coco_*.json", "boxes.parquet", "boxes2d.parquet", "manifest.json"):
            for p in out.glob(pattern):
                p.unlink()
    elif settings_path.exists():
        previous = read_json(settings_path, error=OutputError, what="settings file")
        if previous != settings:
            changed = sorted(
                k for k in set(previous.get("config", {})) | set(settings["config"])
                if previous.get("config", {}).get(k) != settings["config"].get(k)
            ) or [k for k in settings if previous.get(k) != settings[k]]  # fmt: skip
            raise OutputError(
                f"{out}: holds a conversion made with other settings ({', '.join(changed)}); "
                "use --overwrite to start over or another --out"
            )
    elif out.exists() and any(out.iterdir()):
        raise OutputError(f"{out}: folder is not empty and holds no conversion; use --overwrite or another --out")
    try:
        (out / WORK / "records").mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{out}: cannot create output folder ({exc.strerror or exc})") from None
    if not os.access(out, os.W_OK):
        raise OutputError(f"{out}: output folder is not writable")
    remove_stale_temporaries(out)
    if not settings_path.exists():
        write_json(settings_path, settings)


def load_gt_visibility(reader: NuScenesReader) -> dict[str, dict[tuple[str, str], float]] | None:
    """sample -> {(camera, annotation token): true visible fraction} from a synthetic dataroot's side file."""
    path = reader.dataroot / "synthetic" / "visibility.parquet"
    if not path.exists():
        return None
    import pyarrow.parquet as pq

    t = pq.read_table(path).to_pydict()
    out: dict[str, dict[tuple[str, str], float]] = {}
    for s, c, a, f in zip(t["sample_token"], t["camera"], t["sample_annotation_token"], t["visible_fraction"]):
        out.setdefault(s, {})[(c, a)] = f
    return out


# ---------------------------------------------------------------------------------------------------- assembly
def assemble(
    out: Path,
    reader: NuScenesReader,
    split_tokens: dict[str, list[str]],
    done: dict[str, dict[str, Any]],
    failures: dict[str, str],
    classes: ClassMap,
    config: ConvertConfig,
    settings: dict[str, Any],
    cameras: tuple[str, ...] = CAMERAS,
) -> dict[str, Any]:
    """Write coco_<split>.json, boxes.parquet and manifest.json from the keyframe records (of `cameras`)."""
    categories = classes.coco_categories()
    counts: dict[str, Any] = {}
    image_id = 0
    all_tokens = [t for tokens in split_tokens.values() for t in tokens]
    for split, tokens in split_tokens.items():
        images, annotations, per_class, image_id = _split_images_and_annotations(
            tokens, done, classes, image_id, len(cameras)
        )
        _write_coco(out, split, settings, images, annotations, categories)
        counts[split] = {
            "keyframes": sum(1 for t in tokens if t in done),
            "images": len(images),
            "annotations": len(annotations),
            "per_class": per_class,
        }
    converted = [t for t in all_tokens if t in done]
    tensor_info = write_tensors(out, converted, done, config.max_boxes, classes.names, cameras)
    culling = {
        **_culling_totals(done[t] for t in converted),
        "score": culling_score(done.values(), config.min_visibility),
    }
    manifest = _manifest(split_tokens, done, failures, config, settings, categories, counts, culling, tensor_info)
    if cameras != CAMERAS:  # another rig: say which cameras (nuScenes manifests stay as they were)
        manifest["cameras"] = list(cameras)
    write_json(out / "manifest.json", manifest)
    return manifest


def _split_images_and_annotations(
    tokens: list[str], done: dict[str, dict[str, Any]], classes: ClassMap, image_id: int, num_cameras: int = 6
) -> tuple[list[dict[str, Any]], list[dict[str, Any]], dict[str, int], int]:
    """One split's COCO images and annotations from its keyframe records, in keyframe order.

    Image ids continue from `image_id` and every keyframe, converted or not, takes one per camera (so ids do not
    depend on which keyframes failed). Returns (images, annotations, annotations per class, the next image id).
    """
    images: list[dict[str, Any]] = []
    annotations: list[dict[str, Any]] = []
    per_class = dict.fromkeys(classes.names, 0)
    for token in tokens:
        rec = done.get(token)
        if rec is None:
            image_id += num_cameras
            continue
        ids = {}
        for cam_i, img in enumerate(rec["images"]):
            ids[img["camera"]] = image_id + cam_i + 1
            images.append(
                {
                    "id": ids[img["camera"]],
                    **_image_fields(img),
                    "sample_token": token,
                    "scene_name": rec["scene_name"],
                }
            )
        image_id += num_cameras
        for a in rec["annotations"]:
            fields = {k: v for k, v in a.items() if k != "camera"}
            annotations.append({"id": len(annotations) + 1, "image_id": ids[a["camera"]], "iscrowd": 0, **fields})
            per_class[classes.names[a["category_id"] - 1]] += 1
    return images, annotations, per_class, image_id


def _culling_totals(records) -> dict[str, Any]:
    """{"kept": boxes kept, "culled": {reason: boxes culled}} summed over keyframe records."""
    culled = dict.fromkeys(CULL_REASONS, 0)
    kept = 0
    for rec in records:
        for k, v in rec["culled"].items():
            culled[k] += v
        kept += len(rec["annotations"])
    return {"kept": kept, "culled": culled}


def _write_coco(
    out: Path,
    split: str,
    settings: dict[str, Any],
    images: list[dict[str, Any]],
    annotations: list[dict[str, Any]],
    categories: list[dict[str, Any]],
) -> None:
    """Check one split's COCO document against the shared COCO layer and write it to OUT/coco_<split>.json."""
    coco = {
        "info": {
            "description": f"pointglip-data convert: {settings['version']} split {split}",
            "version": __version__,
            "pointglip": {"dataroot": settings["dataroot"], "version": settings["version"], "split": split},
        },
        "licenses": [],
        "images": images,
        "annotations": annotations,
        "categories": categories,
    }
    # The file every later stage reads: held to the shared COCO layer's rules before it is written.
    load_dataset(coco, name=f"coco_{split}.json")
    atomic_write_bytes(out / f"coco_{split}.json", dumps_json(coco))


def _manifest(
    split_tokens: dict[str, list[str]],
    done: dict[str, dict[str, Any]],
    failures: dict[str, str],
    config: ConvertConfig,
    settings: dict[str, Any],
    categories: list[dict[str, Any]],
    counts: dict[str, Any],
    culling: dict[str, Any],
    tensor_info: dict[str, Any],
) -> dict[str, Any]:
    """The manifest document: inputs, settings, splits, counts, culling, file layout and every keyframe's status."""
    all_tokens = [t for tokens in split_tokens.values() for t in tokens]
    return {
        "format": "pointglip-convert-manifest/1",
        "toolkit": {"name": "pointglip-data", "version": __version__},
        "input": {"dataroot": settings["dataroot"], "version": settings["version"]},
        "settings": config.as_dict(),
        "splits": {k: sorted({done[t]["scene_name"] for t in v if t in done}) for k, v in split_tokens.items()},
        "categories": categories,
        "counts": counts,
        "culling": culling,
        "box_tensors": tensor_info,
        "files": {
            "coco": {split: f"coco_{split}.json" for split in split_tokens},
            "box_tensors": "boxes.parquet",
            "boxes2d_table": "boxes2d.parquet",
            "depth_png": "depth/CAM/<sample_token>.png" if config.writes_png else None,
            "rendering_png": "images/CAM/<sample_token>.png" if config.writes_renderings else None,
            "sparse": "sparse/<sample_token>.npz" if config.writes_sparse else None,
            "camera_images": "camera/CAM/<sample_token>.jpg" if config.camera_images else None,
        },
        "keyframes": {
            t: (
                {"status": "done", "split": done[t]["split"]}
                if t in done
                else {"status": "failed", "error": failures.get(t, "not converted")}
            )
            for t in all_tokens
        },
    }


def _image_fields(img: dict[str, Any]) -> dict[str, Any]:
    keys = (
        "file_name",
        "width",
        "height",
        "camera",
        "sample_data_token",
        "timestamp",
        "cam_intrinsic",
        "depth_file",
        "camera_file_name",
        "sparse_file",
        "nuscenes_filename",
    )
    return {k: img[k] for k in keys if k in img}


def write_tensors(
    out: Path,
    tokens: list[str],
    done: dict[str, dict[str, Any]],
    max_boxes: int,
    class_names: list[str],
    cameras: tuple[str, ...] = CAMERAS,
) -> dict[str, Any]:
    largest = max((len(done[t]["boxes3d"]) for t in tokens), default=0)
    m = max_boxes or largest or 1  # one ghost row where no keyframe has a box (an unlabelled split): Arrow needs >= 1
    b3, n3 = pad_boxes([np.array(done[t]["boxes3d"]).reshape(-1, 11) for t in tokens], 11, m)
    b2 = np.zeros((len(tokens), len(cameras), m, 5))
    n2 = np.zeros((len(tokens), len(cameras)), dtype=np.int32)
    for i, t in enumerate(tokens):
        b2[i], n2[i] = pad_boxes([np.array(done[t]["boxes2d"][c]).reshape(-1, 5) for c in cameras], 5, m)
    tensors = BoxTensors(tokens, b3, n3, b2, n2, class_names=tuple(class_names), cameras=tuple(cameras))
    write_box_tensors(out / "boxes.parquet", tensors)
    write_boxes2d_table(out / "boxes2d.parquet", (done[t] for t in tokens), class_names, cameras)
    truncated = sum(1 for t in tokens if len(done[t]["boxes3d"]) > m)
    return {"file": "boxes.parquet", "max_boxes": m, "largest_count": largest, "truncated_keyframes": truncated}


def culling_score(records, threshold: float) -> dict[str, Any] | None:
    """Precision and recall of "kept" against the synthetic ground truth "visible fraction >= threshold"."""
    rows = [d for r in records for d in r.get("decisions", [])]
    if not rows:
        return None
    kept = np.array([r[2] for r in rows], dtype=bool)
    truth = np.array([r[4] for r in rows]) >= threshold
    tp = int((kept & truth).sum())
    fp = int((kept & ~truth).sum())
    fn = int((~kept & truth).sum())
    return {
        "truth": f"synthetic visible fraction >= {threshold}",
        "boxes_in_view": len(rows),
        "true_positives": tp,
        "false_positives": fp,
        "false_negatives": fn,
        "precision": tp / (tp + fp) if tp + fp else None,
        "recall": tp / (tp + fn) if tp + fn else None,
    }


__all__ = ["Job", "convert_dataset", "resolve_splits", "run_job"]
