"""`lift_dataset`: 2D detections on convert's depth maps -> the official nuScenes detection results file.

Per keyframe (a `LiftJob`, parallel over keyframes): the same lidar points convert used (its sweep aggregation,
point cap and seed), a RANSAC ground plane in the ego frame, one box per detection (`frustum.lift_boxes`), velocity
from an earlier sweep, the cross-camera merge and the 500-box cap, then global-frame boxes. The results file holds
every sample of the lifted split(s), is validated with evaluate3d's validator, and is written atomically.
"""

from __future__ import annotations

import os
import time
import zlib
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pointglip_data import __version__
from pointglip_data.convert.config import ConvertConfig
from pointglip_data.convert.keyframe import prepare_points
from pointglip_data.errors import UsageError
from pointglip_data.evaluate3d import DETECTION_NAMES, EXTENSION_BOX, EXTENSION_RESULTS, validate_results
from pointglip_data.geometry.planes import PlaneFit, fit_plane_ransac, plane_distance
from pointglip_data.geometry.transforms import apply_transform, matrix_to_quaternion, yaw_to_quaternion
from pointglip_data.io.atomic import remove_stale_temporaries_of
from pointglip_data.io.jsonio import write_json
from pointglip_data.io.outputs import check_output_file
from pointglip_data.lift.config import LiftConfig
from pointglip_data.lift.frustum import fit_boxes, lift_boxes
from pointglip_data.lift.inputs import (
    ConvertFolder,
    Detections,
    check_convert,
    check_detection_geometry,
    check_images,
    check_priors_cover,
    load_convert,
    load_detections,
)
from pointglip_data.lift.merge import attribute_names, cap_per_sample, merge_across_cameras
from pointglip_data.lift.priors import SizePriors, load_priors_file, priors_from_annotations, priors_from_coco
from pointglip_data.lift.velocity import centroid_velocity
from pointglip_data.nuscenes.pcd import load_pcd_bin
from pointglip_data.nuscenes.reader import NuScenesReader, aggregate_sweeps, open_dataset
from pointglip_data.nuscenes.records import Keyframe, SensorData, transform_sensor_to_sensor

DETECTION_SET = frozenset(DETECTION_NAMES)


@dataclass(frozen=True, eq=False)
class LiftJob:
    """Everything a worker needs for one keyframe (records and arrays only: workers never open the tables)."""

    keyframe: Keyframe
    sweeps: list[SensorData]  # convert's sweep chain (reference first)
    earlier: SensorData | None  # the sweep velocity is measured against
    convert: ConvertConfig
    config: LiftConfig
    camera: np.ndarray  # (D,) index into the keyframe's cameras (the convert folder's, in its order)
    xyxy: np.ndarray  # (D, 4)
    score: np.ndarray  # (D,)
    names: list[str] = field(default_factory=list)
    prior_wlh: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    prior_known: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))


def keyframe_points(keyframe: Keyframe, sweeps: list[SensorData], convert: ConvertConfig) -> np.ndarray:
    """The points (N, 3) float64, keyframe lidar frame, that convert projected for this keyframe (before its
    densification): the same aggregation (motion compensated through each sweep's ego pose), cleaning and cap."""
    agg = aggregate_sweeps(keyframe.dataroot, sweeps, min_distance=0.0)
    points = agg.points.astype(np.float64)
    if convert.sweeps > 1:
        points = np.concatenate([points, agg.sweep_index[:, None].astype(np.float64)], axis=1)
    return prepare_points(points, convert, keyframe.token)[:, :3]


def ground_plane(points_ego: np.ndarray, token: str, config: LiftConfig) -> PlaneFit | None:
    """RANSAC ground plane in the ego frame; triples from the lower half of the cloud (seeded by config and token)."""
    rng = np.random.default_rng([config.seed, zlib.crc32(token.encode())])
    low = points_ego[:, 2] <= np.median(points_ego[:, 2]) if len(points_ego) else np.zeros(0, bool)
    return fit_plane_ransac(
        points_ego,
        rng,
        threshold=config.ground_threshold,
        iterations=config.ransac_iterations,
        max_tilt_deg=config.max_ground_tilt_deg,
        candidates=low,
    )


def run_job(job: LiftJob) -> dict[str, Any]:
    """Lift one keyframe: boxes as global-frame arrays (after merge and cap) and what happened to each detection."""
    kf, cfg = job.keyframe, job.config
    D = len(job.score)
    counts = {"detections": D, "no_box": 0, "from_prior": 0, "merged": 0, "capped": 0}
    empty = {"token": kf.token, "counts": counts, "boxes": []}
    if D == 0:
        return empty
    points = keyframe_points(kf, job.sweeps, job.convert)
    T_ego_from_lidar = kf.lidar.calibration.T_ego_from_sensor
    points_ego = apply_transform(T_ego_from_lidar, points)
    plane = ground_plane(points_ego, kf.token, cfg) if cfg.ground_removal else None
    boxes = lift_boxes(
        kf, points, plane, job.camera, job.xyxy, job.prior_wlh, job.prior_known,
        job.convert.scale, job.convert.min_depth, cfg,
        class_id=np.unique(np.asarray(job.names, dtype=object), return_inverse=True)[1].reshape(-1).astype(np.int64),
        score_2d=job.score,
    )  # fmt: skip
    velocity = np.zeros((D, 2))
    if cfg.velocity and cfg.method == "cluster" and job.earlier is not None:
        raw = load_pcd_bin(kf.dataroot / job.earlier.filename, context=f"sample {kf.token}")
        earlier = apply_transform(T_ego_from_lidar @ transform_sensor_to_sensor(job.earlier, kf.lidar), raw[:, :3])
        if plane is not None:
            earlier = earlier[plane_distance(earlier, plane.normal, plane.offset) > cfg.ground_threshold]
        lag = 1e-6 * (kf.lidar.timestamp - job.earlier.timestamp)
        velocity = centroid_velocity(earlier, lag, boxes.cluster_xy, boxes.num_points, boxes.size_wlh, cfg)
    center, size, yaw = boxes.center.copy(), boxes.size_wlh.copy(), boxes.yaw.copy()
    score = job.score * boxes.quality
    ok = boxes.ok
    counts["no_box"] = int((~ok).sum())
    counts["from_prior"] = int(boxes.from_prior.sum())
    idx = np.flatnonzero(ok)
    if cfg.merge and len(idx) > 1:
        names = [job.names[i] for i in idx]
        keep, owner = merge_across_cameras(
            center[idx, :2], size[idx], yaw[idx], names, job.camera[idx], score[idx], cfg.merge_distance
        )
        counts["merged"] = int((~keep).sum())
        if cfg.method == "cluster" and (~keep).any():
            # one object seen by two cameras: refit the kept box to the union of the merged boxes' points
            group = np.arange(D)
            group[idx] = idx[owner]
            refit = np.unique(group[idx[~keep]])
            take = np.isin(group[boxes.object_det], refit)
            pairs = np.unique(np.column_stack([group[boxes.object_det[take]], boxes.object_row[take]]), axis=0)
            c2, s2, y2, ok2 = fit_boxes(
                points_ego[pairs[:, 1]], pairs[:, 0], D, plane, job.prior_wlh, job.prior_known,
                T_ego_from_lidar[:2, 3], cfg,
            )  # fmt: skip
            refit = refit[ok2[refit]]
            center[refit], size[refit], yaw[refit] = c2[refit], s2[refit], y2[refit]
        idx = idx[keep]
    speed = np.hypot(velocity[:, 0], velocity[:, 1])
    backwards = (speed > 1.0) & (np.cos(yaw - np.arctan2(velocity[:, 1], velocity[:, 0])) < 0)
    yaw[backwards] += np.pi  # a moving object's heading follows its motion
    T_global_from_ego = kf.lidar.ego_pose.T_global_from_ego
    R = T_global_from_ego[:3, :3]
    translation = apply_transform(T_global_from_ego, center)
    rotation = matrix_to_quaternion(R[None] @ _yaw_matrices(yaw))
    vel_global = (np.column_stack([velocity, np.zeros(D)]) @ R.T)[:, :2]
    nus = np.array([job.names[i] in DETECTION_SET for i in idx], dtype=bool)
    kept = []
    for part in (idx[nus], idx[~nus]):  # the 500 cap holds for `results` and for the extension alike
        keep = cap_per_sample(score[part], cfg.max_boxes)
        counts["capped"] += int((~keep).sum())
        kept.append(part[keep])
    idx = np.concatenate(kept)
    idx = idx[np.argsort(-score[idx], kind="stable")]
    names = [job.names[i] for i in idx]
    attrs = attribute_names(names, vel_global[idx])
    out = []
    for k, i in enumerate(idx):
        out.append(
            {
                "sample_token": kf.token,
                "translation": translation[i].tolist(),
                "size": size[i].tolist(),
                "rotation": rotation[i].tolist(),
                "velocity": vel_global[i].tolist(),
                "detection_name": names[k],
                "detection_score": float(score[i]),
                "attribute_name": attrs[k] if names[k] in DETECTION_SET else "",
                EXTENSION_BOX: {
                    "score_2d": float(job.score[i]),
                    "quality": float(boxes.quality[i]),
                    "camera": list(kf.cameras)[int(job.camera[i])],
                    "bbox_xyxy": job.xyxy[i].tolist(),
                    "num_points": int(boxes.num_points[i]),
                    "coverage": float(boxes.coverage[i]),
                    "from_prior": bool(boxes.from_prior[i]),
                },
            }
        )
    return {"token": kf.token, "counts": counts, "boxes": out}


def _yaw_matrices(yaw: np.ndarray) -> np.ndarray:
    from pointglip_data.geometry.transforms import quaternion_to_matrix

    return quaternion_to_matrix(yaw_to_quaternion(yaw))


def earlier_sweep(reader: NuScenesReader, keyframe: Keyframe, lag_s: float, max_steps: int = 20) -> SensorData | None:
    """The lidar sweep before the keyframe whose time lag is nearest to lag_s (None: the keyframe has no earlier)."""
    best, best_err = None, np.inf
    data = keyframe.lidar
    for _ in range(max_steps):
        if not data.prev:
            break
        data = reader.sensor_data(data.prev)
        lag = 1e-6 * (keyframe.lidar.timestamp - data.timestamp)
        if abs(lag - lag_s) < best_err:
            best, best_err = data, abs(lag - lag_s)
        if lag >= lag_s:
            break
    return best


def resolve_priors(
    folder: ConvertFolder, reader: NuScenesReader, lifted: list[str], size_priors: str | os.PathLike[str] | None
) -> SizePriors:
    """--size-priors, else a training split's COCO box3d sizes in the convert folder, else the dataroot's
    annotations of training samples; never the split(s) being lifted (UsageError when nothing else exists)."""
    if size_priors is not None:
        return load_priors_file(size_priors)
    train = [s for s in folder.coco_files if "train" in s and s not in lifted and folder.coco_files[s].exists()]
    if train:
        return priors_from_coco(folder.coco_files[train[0]])
    from pointglip_data.convert.pipeline import resolve_splits

    lifted_tokens = {t for s in lifted for t in folder.splits.get(s, [])}
    try:
        splits = resolve_splits(reader, None)
    except UsageError:
        splits = {}
    names, sizes, used = [], [], []
    for name, tokens in splits.items():
        if "train" not in name:
            continue
        for t in tokens:
            if t in lifted_tokens:
                continue
            ann = reader.annotations(t)
            names += list(ann.category_names)
            sizes.append(ann.size)
        used.append(name)
    if not names:
        raise UsageError(
            "no training split to take size priors from (the convert folder has no other split with 'train' in its "
            f"name and {reader.dataroot} has none outside the lifted split); give --size-priors"
        )
    return priors_from_annotations(
        names, np.concatenate(sizes), f"{reader.dataroot} annotations of split {', '.join(used)}"
    )


def lift_dataset(
    dataroot: str | os.PathLike[str],
    version: str,
    convert: str | os.PathLike[str],
    detections: str | os.PathLike[str],
    out: str | os.PathLike[str],
    config: LiftConfig | None = None,
    *,
    size_priors: str | os.PathLike[str] | None = None,
    split: str | None = None,
    workers: int = 1,
    overwrite: bool = False,
    on_start: Callable[[int], None] | None = None,
    on_keyframe: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Lift detections to 3D and write the results file `out`; returns the summary. Nothing is written on error."""
    started = time.perf_counter()
    config = config or LiftConfig()
    config.validate()
    out = Path(out)
    check_output(out, overwrite)
    reader = open_dataset(dataroot, version)
    folder = load_convert(convert)
    check_convert(folder, reader)
    dets = load_detections(detections, folder)
    check_detection_geometry(dets, folder, detections)
    lifted = lifted_splits(folder, dets, split, str(detections))
    priors = resolve_priors(folder, reader, lifted, size_priors)
    if size_priors is not None:
        check_priors_cover(priors.sizes, str(size_priors), dets)
    tokens = [t for s in lifted for t in folder.splits[s]]
    jobs = make_jobs(reader, folder, dets, tokens, priors, config)
    if on_start:
        on_start(len(jobs))
    results: dict[str, dict[str, Any]] = {}
    if workers <= 1:
        for job in jobs:
            results[job.keyframe.token] = run_job(job)
            if on_keyframe:
                on_keyframe(job.keyframe.token)
    else:
        with ProcessPoolExecutor(max_workers=workers, initializer=_worker_init) as pool:
            futures = {pool.submit(run_job, job): job.keyframe.token for job in jobs}
            try:
                for fut in as_completed(futures):
                    results[futures[fut]] = fut.result()
                    if on_keyframe:
                        on_keyframe(futures[fut])
            except BaseException:
                for f in futures:
                    f.cancel()
                raise
    obj, summary = assemble(results, tokens, config, folder, priors)
    validate_results(obj, str(out), sample_tokens=tokens)
    remove_stale_temporaries_of(out)  # a killed run's half-written file
    write_json(out, obj, indent=False)
    summary.update(
        output=str(out), splits=lifted, seconds=time.perf_counter() - started, workers=workers, keyframes=len(tokens)
    )
    return summary


def _worker_init() -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")


def check_output(out: Path, overwrite: bool) -> None:
    """The results file must be new (or --overwrite) and its folder writable; checked before any work."""
    check_output_file(out, overwrite, what="results file", example="boxes3d.json")


def lifted_splits(folder: ConvertFolder, dets: Detections, split: str | None, source: str = "detections") -> list[str]:
    """The split(s) whose samples the results file covers: --split, else those holding the detections' images."""
    if split is not None:
        if split not in folder.splits:
            raise UsageError(f"--split {split}: not a split of {folder.path} (it has {', '.join(folder.splits)})")
        outside = [i for i, r in enumerate(dets.image_row) if folder.image_split[r] != split]
        if outside:
            r = int(dets.image_row[outside[0]])
            raise UsageError(
                f"{source}[{outside[0]}]: image {int(folder.image_ids[r])} is in split "
                f"'{folder.image_split[r]}', not --split {split}"
            )
        return [split]
    if len(dets) == 0:
        raise UsageError(f"{source}: the detections file is empty; give --split to write a results file with no boxes")
    present = {folder.image_split[r] for r in dets.image_row}
    return [s for s in folder.splits if s in present]


def make_jobs(
    reader: NuScenesReader,
    folder: ConvertFolder,
    dets: Detections,
    tokens: list[str],
    priors: SizePriors,
    config: LiftConfig,
) -> list[LiftJob]:
    sample_of_det = np.array([folder.image_sample[r] for r in dets.image_row], dtype=object)
    image_rows: dict[str, list[int]] = {}
    for r, t in enumerate(folder.image_sample):
        image_rows.setdefault(t, []).append(r)
    order = np.argsort(sample_of_det, kind="stable")
    sorted_tokens = sample_of_det[order]
    prior_wlh, known = priors.lookup(dets.name)
    jobs = []
    for token in tokens:
        lo, hi = np.searchsorted(sorted_tokens, [token, token + "\x7f"]) if len(order) else (0, 0)
        ids = order[lo:hi]
        ids = ids[sorted_tokens[lo:hi] == token] if len(ids) else ids
        kf = reader.keyframe(token, folder.cameras)
        check_images(folder, np.array(image_rows.get(token, []), dtype=np.int64), kf)
        need_earlier = config.velocity and config.method == "cluster" and len(ids)
        jobs.append(
            LiftJob(
                keyframe=kf,
                sweeps=reader.sweep_chain(kf, folder.config.sweeps),
                earlier=earlier_sweep(reader, kf, config.velocity_lag) if need_earlier else None,
                convert=folder.config,
                config=config,
                camera=folder.image_camera[dets.image_row[ids]],
                xyxy=dets.xyxy[ids],
                score=dets.score[ids],
                names=[dets.name[i] for i in ids],
                prior_wlh=prior_wlh[ids],
                prior_known=known[ids],
            )
        )
    return jobs


def assemble(
    results: dict[str, dict[str, Any]],
    tokens: list[str],
    config: LiftConfig,
    folder: ConvertFolder,
    priors: SizePriors,
) -> tuple[dict[str, Any], dict[str, Any]]:
    """The results object (samples in split order) and the summary."""
    nus: dict[str, list] = {}
    ext: dict[str, list] = {}
    totals = {"detections": 0, "no_box": 0, "from_prior": 0, "merged": 0, "capped": 0}
    per_class: dict[str, int] = {}
    for t in tokens:
        r = results[t]
        for k in totals:
            totals[k] += r["counts"][k]
        nus[t] = [b for b in r["boxes"] if b["detection_name"] in DETECTION_SET]
        other = [b for b in r["boxes"] if b["detection_name"] not in DETECTION_SET]
        if other:
            ext[t] = other
        for b in r["boxes"]:
            per_class[b["detection_name"]] = per_class.get(b["detection_name"], 0) + 1
    meta = {
        "use_camera": False,
        "use_lidar": True,
        "use_radar": False,
        "use_map": False,
        "use_external": False,
        "pointglip": {
            "tool": "pointglip lift",
            "version": __version__,
            "convert": str(folder.path),
            "config": config.as_dict(),
            "size_priors": priors.source,
        },
    }
    obj: dict[str, Any] = {"meta": meta, "results": nus}
    if ext:
        obj[EXTENSION_RESULTS] = ext
    boxes = sum(len(v) for v in nus.values())
    summary = {
        **totals,
        "boxes": boxes,
        "open_vocabulary_boxes": sum(len(v) for v in ext.values()),
        "per_class": dict(sorted(per_class.items())),
        "size_priors": priors.to_dict(),
    }
    return obj, summary
