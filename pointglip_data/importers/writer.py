"""Write a nuScenes-format dataroot from source logs that the importers (av2, kitti) have read into records.

An importer reads its dataset into `SourceLog`s: the sensors of the rig (frame and intrinsics in the ego frame),
then one `SourceFrame` per lidar keyframe with its ego pose, its sweep in the lidar frame and its boxes in the ego
frame. `write_dataroot` turns them into the 13 tables (`VERSION/*.json`), `samples/LIDAR_TOP/*.pcd.bin` and the
devkit's custom splits (`VERSION/splits.json`), in a temporary folder next to the output that is checked with the
toolkit's own reader and then renamed into place, so a failed import leaves nothing half-written.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import os
import shutil
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pointglip_data.errors import DatasetFormatError, OutputError
from pointglip_data.geometry.boxes3d import points_in_boxes, transform_boxes
from pointglip_data.geometry.transforms import invert_transform, matrix_to_quaternion
from pointglip_data.io.atomic import atomic_write_bytes, pid_alive
from pointglip_data.io.jsonio import dumps_json
from pointglip_data.nuscenes.pcd import encode_pcd_bin
from pointglip_data.nuscenes.reader import open_dataset
from pointglip_data.nuscenes.records import LIDAR
from pointglip_data.synth.categories import ATTRIBUTES, CATEGORIES, VISIBILITY_LEVELS

# token of each nuScenes visibility level (v0-40 .. v80-100)
VISIBILITY_TOKENS: dict[str, str] = {level: tok for tok, level, _, _ in VISIBILITY_LEVELS}
NUSCENES_CATEGORIES: frozenset[str] = frozenset(c.name for c in CATEGORIES)
ATTRIBUTE_NAMES: frozenset[str] = frozenset(n for n, _ in ATTRIBUTES)


@dataclass(frozen=True, eq=False)
class SourceSensor:
    """One sensor of the rig: `channel` (the nuScenes sensor channel), `modality` ("lidar" or "camera"), its 4x4
    `T_ego_from_sensor`, and for cameras the (3, 3) pinhole `intrinsic` and the image size in pixels."""

    channel: str
    modality: str
    T_ego_from_sensor: np.ndarray  # (4, 4) float64, rigid
    intrinsic: np.ndarray | None = None  # (3, 3) float64, cameras only
    width: int = 0
    height: int = 0


@dataclass(frozen=True, eq=False)
class SourceBoxes:
    """The M labelled boxes of one keyframe, in the ego frame: row i of every field is box i."""

    track_ids: tuple[str, ...]  # the source's track (or object) ids: instance tokens derive from them
    categories: tuple[str, ...]  # nuScenes category names (already mapped)
    center_ego: np.ndarray  # (M, 3) float64, box centre, metres
    size_wlh: np.ndarray  # (M, 3) float64, (width, length, height), metres
    rotation_ego: np.ndarray  # (M, 4) float64, (w, x, y, z)
    visibility: tuple[str, ...]  # nuScenes visibility level ("v0-40" ... "v80-100") or "" when unknown
    attributes: tuple[tuple[str, ...], ...]  # nuScenes attribute names

    def __len__(self) -> int:
        return len(self.track_ids)


@dataclass(frozen=True, eq=False)
class SourceFrame:
    """One lidar keyframe: its time, the ego pose, the sweep (N, 5) float32 (x, y, z in the lidar frame, intensity,
    ring), the camera images present (channel -> (timestamp us, bytes, extension)) and the boxes."""

    timestamp_us: int
    T_global_from_ego: np.ndarray  # (4, 4) float64
    points_lidar: np.ndarray  # (N, 5) float32
    boxes: SourceBoxes
    images: dict[str, tuple[int, bytes, str]]


@dataclass(frozen=True, eq=False)
class SourceLog:
    """One drive (a nuScenes log and scene): the rig (lidar first, then cameras) and its keyframes in time order."""

    name: str  # scene name (unique in the dataroot)
    split: str  # the source split it came from (the devkit's custom split name)
    vehicle: str
    location: str
    date_captured: str
    description: str
    sensors: tuple[SourceSensor, ...]
    frames: tuple[SourceFrame, ...]


def make_token(dataset: str, *parts: object) -> str:
    """A deterministic 32-hex token (nuScenes' token shape) for `parts` of dataset `dataset`."""
    return hashlib.md5("/".join([dataset, *map(str, parts)]).encode()).hexdigest()


def rigid_parts(T: np.ndarray) -> tuple[list[float], list[float]]:
    """(translation [3], rotation quaternion (w, x, y, z) [4]) of a rigid 4x4 `T`, as the tables store them."""
    return T[:3, 3].tolist(), matrix_to_quaternion(T[:3, :3]).tolist()


def count_points_in_boxes(points_lidar: np.ndarray, T_ego_from_lidar: np.ndarray, boxes: SourceBoxes) -> np.ndarray:
    """Points of the sweep inside each box (M,) int64, with the devkit's points_in_box test in the lidar frame."""
    centers, rots = transform_boxes(invert_transform(T_ego_from_lidar), boxes.center_ego, boxes.rotation_ego)
    return points_in_boxes(points_lidar[:, :3], centers, boxes.size_wlh, rots).sum(axis=1).astype(np.int64)


class TableBuilder:
    """Collects the 13 tables of a dataroot one log at a time (`add`), handing each log's files to `write_file` as
    it goes, so a dataset never has to be held in memory whole; `tables()` gives the finished tables."""

    def __init__(self, dataset: str, write_file: Callable[[str, bytes], None]) -> None:
        self.dataset = dataset
        self.write_file = write_file
        self.rows: dict[str, list[dict[str, Any]]] = {name: [] for name in _LOG_TABLES}
        self.sensors: dict[str, str] = {}  # channel -> modality, in first-seen order
        self.instances: dict[str, dict[str, Any]] = {}
        self.anns_of: dict[str, list[dict[str, Any]]] = {}
        self.categories: dict[str, int] = {}  # annotations per category
        self.splits: dict[str, list[str]] = {}  # the devkit's custom splits: `{dataset}_{split}` -> scene names

    def add(self, log: SourceLog) -> None:
        """Append one log's rows and write its files."""
        for s in log.sensors:
            self.sensors.setdefault(s.channel, s.modality)
        for f in log.frames:
            for c in f.boxes.categories:
                self.categories[c] = self.categories.get(c, 0) + 1
        self.splits.setdefault(f"{self.dataset}_{log.split}", []).append(log.name)
        _add_log(self.dataset, log, self.rows, self.write_file, self.instances, self.anns_of)

    def tables(self) -> dict[str, list[dict[str, Any]]]:
        """The 13 tables: the static ones, the sensors seen, every log's rows, instances and their linked annotations."""
        tok = functools.partial(make_token, self.dataset)
        extra = sorted(c for c in self.categories if c not in NUSCENES_CATEGORIES)
        tables: dict[str, list[dict[str, Any]]] = {
            "category": [{"token": tok("category", c.name), "name": c.name, "description": c.description} for c in CATEGORIES]
            + [{"token": tok("category", c), "name": c, "description": f"{self.dataset} class with no nuScenes category"} for c in extra],
            "attribute": [{"token": tok("attribute", n), "name": n, "description": d} for n, d in ATTRIBUTES],
            "visibility": [{"token": t, "level": lvl, "description": d} for t, lvl, d, _ in VISIBILITY_LEVELS],
            "sensor": [{"token": tok("sensor", ch), "channel": ch, "modality": m} for ch, m in self.sensors.items()],
            **self.rows,
        }  # fmt: skip
        annotations = []
        for inst_token, inst in self.instances.items():
            anns = self.anns_of[inst_token]
            _link(anns)
            inst.update(
                nbr_annotations=len(anns),
                first_annotation_token=anns[0]["token"],
                last_annotation_token=anns[-1]["token"],
            )
            annotations += anns
        tables["sample_annotation"] = annotations
        tables["instance"] = list(self.instances.values())
        tables["map"] = [
            {
                "token": tok("map", "none"),
                "log_tokens": [r["token"] for r in tables["log"]],
                "category": "semantic_prior",
                "filename": "",
            }
        ]
        return tables


_LOG_TABLES = ("calibrated_sensor", "ego_pose", "log", "scene", "sample", "sample_data")


def build_tables(dataset: str, logs: Iterable[SourceLog]) -> tuple[dict[str, list[dict[str, Any]]], dict[str, bytes]]:
    """The 13 tables and the files (relative path -> bytes) of `logs`, in memory (for tests and small sources)."""
    files: dict[str, bytes] = {}
    builder = TableBuilder(dataset, files.__setitem__)
    for log in logs:
        builder.add(log)
    return builder.tables(), files


def _add_log(
    dataset: str,
    log: SourceLog,
    tables: dict[str, list[dict[str, Any]]],
    write_file: Callable[[str, bytes], None],
    instances: dict[str, dict[str, Any]],
    anns_of: dict[str, list[dict[str, Any]]],
) -> None:
    """Append one log's rows (calibration, log, scene, samples, sample_data, ego poses, annotations) in place and
    write its files (the sweeps, the images present)."""
    tok = lambda *p: make_token(dataset, *p)
    cs_token: dict[str, str] = {}
    for s in log.sensors:
        cs_token[s.channel] = tok("calibrated_sensor", log.name, s.channel)
        translation, rotation = rigid_parts(s.T_ego_from_sensor)
        tables["calibrated_sensor"].append(
            {
                "token": cs_token[s.channel],
                "sensor_token": tok("sensor", s.channel),
                "translation": translation,
                "rotation": rotation,
                "camera_intrinsic": s.intrinsic.tolist() if s.intrinsic is not None else [],
            }
        )
    lidar = next(s for s in log.sensors if s.channel == LIDAR)
    cameras = [s for s in log.sensors if s.modality == "camera"]
    log_token = tok("log", log.name)
    tables["log"].append(
        {
            "token": log_token,
            "logfile": log.name,
            "vehicle": log.vehicle,
            "date_captured": log.date_captured,
            "location": log.location,
        }
    )
    sample_tokens = [tok("sample", log.name, f.timestamp_us) for f in log.frames]
    tables["scene"].append(
        {
            "token": tok("scene", log.name),
            "log_token": log_token,
            "nbr_samples": len(log.frames),
            "first_sample_token": sample_tokens[0],
            "last_sample_token": sample_tokens[-1],
            "name": log.name,
            "description": log.description,
        }
    )
    chains: dict[str, list[dict[str, Any]]] = {ch: [] for ch in cs_token}
    for k, frame in enumerate(log.frames):
        ts = frame.timestamp_us
        sample_token = sample_tokens[k]
        tables["sample"].append(
            {
                "token": sample_token,
                "timestamp": ts,
                "prev": sample_tokens[k - 1] if k else "",
                "next": sample_tokens[k + 1] if k + 1 < len(sample_tokens) else "",
                "scene_token": tok("scene", log.name),
            }
        )
        ep_token = tok("ego_pose", log.name, ts)
        translation, rotation = rigid_parts(frame.T_global_from_ego)
        tables["ego_pose"].append(
            {"token": ep_token, "timestamp": ts, "rotation": rotation, "translation": translation}
        )
        lidar_file = f"samples/{LIDAR}/{log.name}__{LIDAR}__{ts}.pcd.bin"
        write_file(lidar_file, encode_pcd_bin(frame.points_lidar))
        chains[LIDAR].append(_sample_data(tok("sample_data", log.name, LIDAR, ts), sample_token, ep_token,
                                          cs_token[LIDAR], ts, "pcd", 0, 0, lidar_file))  # fmt: skip
        for cam in cameras:
            cam_ts, image, ext = frame.images.get(cam.channel, (ts, b"", "jpg"))
            cam_ep = ep_token
            if cam_ts != ts:  # the image's own time: the keyframe's ego pose stands in (the source has one pose)
                cam_ep = tok("ego_pose", log.name, cam.channel, cam_ts)
                tables["ego_pose"].append(
                    {"token": cam_ep, "timestamp": cam_ts, "rotation": rotation, "translation": translation}
                )
            name = f"samples/{cam.channel}/{log.name}__{cam.channel}__{cam_ts}.{ext}"
            if image:
                write_file(name, image)
            chains[cam.channel].append(_sample_data(tok("sample_data", log.name, cam.channel, ts), sample_token, cam_ep,
                                                    cs_token[cam.channel], cam_ts, ext, cam.width, cam.height, name))  # fmt: skip
        _add_annotations(dataset, log, frame, sample_token, lidar, tables, instances, anns_of)
    for rows in chains.values():
        _link(rows)
        tables["sample_data"] += rows


def _add_annotations(
    dataset: str,
    log: SourceLog,
    frame: SourceFrame,
    sample_token: str,
    lidar: SourceSensor,
    tables: dict[str, list[dict[str, Any]]],
    instances: dict[str, dict[str, Any]],
    anns_of: dict[str, list[dict[str, Any]]],
) -> None:
    tok = lambda *p: make_token(dataset, *p)
    boxes = frame.boxes
    if not len(boxes):
        return
    counts = count_points_in_boxes(frame.points_lidar, lidar.T_ego_from_sensor, boxes)
    centers, rots = transform_boxes(frame.T_global_from_ego, boxes.center_ego, boxes.rotation_ego)
    for i in range(len(boxes)):
        inst_token = tok("instance", log.name, boxes.track_ids[i])
        if inst_token not in instances:
            instances[inst_token] = {"token": inst_token, "category_token": tok("category", boxes.categories[i])}
            anns_of[inst_token] = []
        vis = boxes.visibility[i]
        anns_of[inst_token].append(
            {
                "token": tok("sample_annotation", log.name, boxes.track_ids[i], frame.timestamp_us),
                "sample_token": sample_token,
                "instance_token": inst_token,
                "visibility_token": VISIBILITY_TOKENS[vis] if vis else "",
                "attribute_tokens": [tok("attribute", a) for a in boxes.attributes[i]],
                "translation": centers[i].tolist(),
                "size": boxes.size_wlh[i].tolist(),
                "rotation": rots[i].tolist(),
                "prev": "",
                "next": "",
                "num_lidar_pts": int(counts[i]),
                "num_radar_pts": 0,
            }
        )


def _sample_data(
    token: str,
    sample_token: str,
    ep_token: str,
    cs_token: str,
    ts: int,
    fmt: str,
    width: int,
    height: int,
    filename: str,
) -> dict[str, Any]:
    return {
        "token": token,
        "sample_token": sample_token,
        "ego_pose_token": ep_token,
        "calibrated_sensor_token": cs_token,
        "timestamp": ts,
        "fileformat": fmt,
        "is_key_frame": True,
        "height": height,
        "width": width,
        "filename": filename,
        "prev": "",
        "next": "",
    }


def _link(rows: list[dict[str, Any]]) -> None:
    for a, b in zip(rows[:-1], rows[1:]):
        a["next"] = b["token"]
        b["prev"] = a["token"]


def prepare_output(out: Path, overwrite: bool) -> None:
    """Refuse an existing, non-empty `out` unless `overwrite` (OutputError); the parent must be creatable."""
    if out.exists() and (not out.is_dir() or any(out.iterdir())) and not overwrite:
        raise OutputError(f"{out}: already exists (use --overwrite to replace it)")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{out.parent}: cannot create output folder ({exc.strerror or exc})") from None
    if not os.access(out.parent, os.W_OK):
        raise OutputError(f"{out.parent}: output folder is not writable")


def write_dataroot(
    dataset: str, version: str, logs: Iterable[SourceLog], out: Path, *, overwrite: bool
) -> dict[str, Any]:
    """Write `logs` (read one at a time) as the nuScenes-format dataroot `out` (tables in `out/version`),
    atomically; return a summary.

    Everything goes to a temporary sibling folder, which the toolkit's reader must open without an error, and is
    then renamed onto `out` (an existing `out` is replaced only with `overwrite`)."""
    prepare_output(out, overwrite)
    _remove_leftovers(out)
    tmp = out.parent / f".{out.name}.importing-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        builder = TableBuilder(dataset, lambda rel, data: atomic_write_bytes(tmp / rel, data, fsync=False))
        for log in logs:
            builder.add(log)
        tables = builder.tables()
        if not tables["sample"]:
            raise DatasetFormatError(f"{dataset}: the source holds no lidar keyframe to import")
        for name, records in tables.items():
            atomic_write_bytes(tmp / version / f"{name}.json", dumps_json(records), fsync=False)
        atomic_write_bytes(tmp / version / "splits.json", dumps_json(builder.splits), fsync=False)
        # the toolkit's own reader (an error here is the importer's bug, not the user's), writing no table cache: the
        # output is the dataroot alone, the same bytes on every run (the first command that opens it builds the cache)
        open_dataset(tmp, version, cache=False)
        _replace(tmp, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return {
        "dataroot": str(out),
        "version": version,
        "scenes": len(tables["scene"]),
        "keyframes": len(tables["sample"]),
        "annotations": len(tables["sample_annotation"]),
        "instances": len(tables["instance"]),
        "cameras": [s["channel"] for s in tables["sensor"] if s["modality"] == "camera"],
        "categories": dict(sorted(builder.categories.items())),
        "splits": {k: len(v) for k, v in builder.splits.items()},
    }


def _remove_leftovers(out: Path) -> None:
    """Remove what a killed import of `out` left beside it: its temporary folder and an older `out` moved aside
    (`.OUT.importing-PID`, `.OUT.replaced-PID` of processes no longer running)."""
    if not out.parent.is_dir():
        return
    for kind in ("importing", "replaced"):
        for p in out.parent.glob(f".{out.name}.{kind}-*"):
            pid = p.name.rsplit("-", 1)[-1]
            if p.is_dir() and not (pid.isdigit() and pid_alive(int(pid))):
                shutil.rmtree(p, ignore_errors=True)


def _replace(tmp: Path, out: Path) -> None:
    """Rename `tmp` onto `out`; an existing `out` is moved aside first and removed once the rename succeeded."""
    old = out.parent / f".{out.name}.replaced-{os.getpid()}"
    try:
        if out.exists():
            os.replace(out, old)
        os.replace(tmp, out)
    except OSError as exc:
        if old.exists() and not out.exists():
            with contextlib.suppress(OSError):
                os.replace(old, out)
        raise OutputError(f"{out}: cannot write the dataroot ({exc.strerror or exc})") from None
    shutil.rmtree(old, ignore_errors=True)
