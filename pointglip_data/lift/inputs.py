"""The inputs of a lift, checked at the boundary: convert's output folder (manifest + COCO files) and detections.

`load_convert(folder)` -> `ConvertFolder` (which image is which keyframe and camera, the convert settings);
`check_convert(folder, reader)` raises when the folder was made from another dataroot or version;
`load_detections(path, folder)` -> `Detections` (columns), CocoFormatError naming the file and entry otherwise.
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pointglip_data.coco import load_dataset, parse_coco_json, result_problem
from pointglip_data.convert.config import ConvertConfig
from pointglip_data.convert.keyframe import output_camera
from pointglip_data.errors import CocoFormatError, DatasetFormatError, PointglipWarning, UsageError
from pointglip_data.io.jsonio import read_bytes, read_json
from pointglip_data.lift.priors import detection_name
from pointglip_data.nuscenes.reader import NuScenesReader
from pointglip_data.nuscenes.records import CAMERAS, Keyframe


@dataclass(frozen=True, eq=False)
class ConvertFolder:
    """What lift needs from a convert output folder. Image rows are in COCO file order, all splits together."""

    path: Path
    manifest: dict[str, Any]
    config: ConvertConfig
    version: str
    dataroot: str
    splits: dict[str, list[str]]  # split -> sample tokens, in COCO order
    coco_files: dict[str, Path]
    image_ids: np.ndarray  # (I,) int64, sorted
    image_sample: list[str]  # (I,) sample token of each image (same order as image_ids)
    image_camera: np.ndarray  # (I,) int64 index into `cameras`
    image_split: list[str]
    image_size: np.ndarray  # (I, 2) width, height
    image_intrinsic: np.ndarray  # (I, 3, 3)
    image_sample_data: list[str]
    categories: dict[int, tuple[str, str]]  # COCO id -> (category name, class name lift writes)
    cameras: tuple[str, ...] = CAMERAS  # the cameras convert rendered, in order (the manifest's, else nuScenes')
    annotation_tokens: tuple[str, ...] = ()  # (A,) sample_annotation_token of each COCO annotation that has one
    annotation_size: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # (A, 3) its box3d size w, l, h
    annotation_where: tuple[str, ...] = ()  # (A,) "coco_<split>.json: annotation <id>", for messages

    def rows_of(self, ids: np.ndarray) -> np.ndarray:
        """Row of each image id (D,), -1 where the id is not an image of this folder."""
        at = np.minimum(np.searchsorted(self.image_ids, ids), max(len(self.image_ids) - 1, 0))
        found = len(self.image_ids) > 0
        return np.where(found & (self.image_ids[at] == ids), at, -1) if found else np.full(len(ids), -1)


def load_convert(folder: str | os.PathLike[str]) -> ConvertFolder:
    """Read manifest.json and every coco_<split>.json it lists."""
    root = Path(folder)
    mpath = root / "manifest.json"
    manifest = read_json(mpath, error=UsageError, what="convert manifest (is --convert a convert output folder?)")
    try:
        settings = manifest["settings"]
        known = set(ConvertConfig.__dataclass_fields__)
        config = ConvertConfig(**{k: v for k, v in settings.items() if k in known})
        version = manifest["input"]["version"]
        dataroot = manifest["input"]["dataroot"]
        coco_files = {s: root / f for s, f in manifest["files"]["coco"].items()}
        cameras = tuple(str(c) for c in manifest.get("cameras") or CAMERAS)
    except (KeyError, TypeError, AttributeError) as exc:
        raise UsageError(f"{mpath}: not a convert manifest (missing {exc})") from None
    ids, samples, cams, splits_of, sizes, intr, sds = [], [], [], [], [], [], []
    ann_tokens: list[str] = []
    ann_sizes: list[list[float]] = []
    ann_where: list[str] = []
    splits: dict[str, list[str]] = {}
    categories: dict[int, tuple[str, str]] = {}
    for split, path in coco_files.items():
        coco = load_dataset(path, keep_records=True, what="COCO file of the conversion").raw  # the COCO layer's rules
        tokens: dict[str, None] = {}
        for i, im in enumerate(coco["images"]):
            try:
                ids.append(int(im["id"]))
                samples.append(str(im["sample_token"]))
                cams.append(cameras.index(im["camera"]))
                sizes.append((int(im["width"]), int(im["height"])))
                intr.append(np.asarray(im["cam_intrinsic"], dtype=np.float64).reshape(3, 3))
                sds.append(str(im["sample_data_token"]))
            except (KeyError, ValueError, TypeError) as exc:
                raise CocoFormatError(
                    f"{path}: images[{i}]: not an image written by convert ({type(exc).__name__}: {exc})"
                ) from None
            splits_of.append(split)
            tokens[samples[-1]] = None
        splits[split] = list(tokens)
        for a in coco["annotations"]:
            box3d = a.get("box3d")
            if isinstance(a.get("sample_annotation_token"), str) and isinstance(box3d, list) and len(box3d) == 10:
                ann_tokens.append(a["sample_annotation_token"])
                ann_sizes.append(box3d[3:6])
                ann_where.append(f"{path}: annotation {a['id']}")
        for c in coco.get("categories", []):
            categories[int(c["id"])] = (str(c["name"]), detection_name(str(c["name"]), c.get("nuscenes_name")))
    order = np.argsort(np.array(ids, dtype=np.int64), kind="stable")
    image_ids = np.array(ids, dtype=np.int64)[order]
    if len(image_ids) > 1 and (np.diff(image_ids) == 0).any():
        dup = int(image_ids[np.flatnonzero(np.diff(image_ids) == 0)[0]])
        raise CocoFormatError(f"{root}: image id {dup} appears twice in the COCO files")
    pick = lambda seq: [seq[i] for i in order]
    return ConvertFolder(
        path=root,
        manifest=manifest,
        config=config,
        version=str(version),
        dataroot=str(dataroot),
        splits=splits,
        coco_files=coco_files,
        image_ids=image_ids,
        image_sample=pick(samples),
        image_camera=np.array(cams, dtype=np.int64)[order],
        image_split=pick(splits_of),
        image_size=np.array(sizes, dtype=np.int64).reshape(-1, 2)[order],
        image_intrinsic=np.array(intr).reshape(-1, 3, 3)[order],
        image_sample_data=pick(sds),
        categories=categories,
        cameras=cameras,
        annotation_tokens=tuple(ann_tokens),
        annotation_size=np.asarray(ann_sizes, dtype=np.float64).reshape(-1, 3),
        annotation_where=tuple(ann_where),
    )


def check_convert(folder: ConvertFolder, reader: NuScenesReader) -> None:
    """Raise DatasetFormatError when `folder` was not made from this dataroot and version (the version, or a
    sample token the dataroot lacks). `check_images` checks each keyframe's cameras as its job is built."""
    mpath = folder.path / "manifest.json"
    if folder.version != reader.version:
        raise DatasetFormatError(
            f"{mpath}: input.version: the convert folder was made from version '{folder.version}', "
            f"not '{reader.version}' (dataroot {reader.dataroot})"
        )
    tokens = sorted(set(folder.image_sample))
    rows = reader.tables["sample"].rows(np.array([t.encode("ascii", "replace") for t in tokens]))
    missing = [t for t, r in zip(tokens, rows) if r < 0]
    if missing:
        more = f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""
        raise DatasetFormatError(
            f"{mpath}: sample {missing[0]} of the convert folder is not in {reader.dataroot}/{reader.version}{more} "
            f"(the folder was made from {folder.dataroot})"
        )
    _check_annotations(folder, reader)
    if _resolved(folder.dataroot) != _resolved(reader.dataroot):
        warnings.warn(
            PointglipWarning(
                f"{mpath}: input.dataroot: the convert folder was made from {folder.dataroot}, not "
                f"{reader.dataroot}; its samples and boxes match this dataroot, so it is taken as a copy of it"
            ),
            stacklevel=2,
        )


def _resolved(path: str | os.PathLike[str]) -> str:
    try:
        return str(Path(path).resolve())
    except OSError:
        return str(path)


def _check_annotations(folder: ConvertFolder, reader: NuScenesReader) -> None:
    """Each box the convert folder's COCO files record (its sample_annotation_token and box3d size) must be the
    dataroot's: another dataroot can share the sample tokens (a synthetic dataset made with the same seed) and not
    the boxes. DatasetFormatError naming the first box that differs."""
    if not folder.annotation_tokens:
        return
    table = reader.tables["sample_annotation"]
    rows = table.rows(np.array([t.encode("ascii", "replace") for t in folder.annotation_tokens]))
    where = f"the convert folder was made from another dataroot ({folder.dataroot}) than {reader.dataroot}"
    missing = np.flatnonzero(rows < 0)
    if len(missing):
        k = int(missing[0])
        more = f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""
        raise DatasetFormatError(
            f"{folder.annotation_where[k]}: sample_annotation_token {folder.annotation_tokens[k]} is not in "
            f"{reader.dataroot}/{reader.version}{more}: {where}"
        )
    size = np.asarray(table["size"])[rows]
    differ = np.flatnonzero(np.abs(size - folder.annotation_size).max(axis=1) > 1e-3)
    if len(differ):
        k = int(differ[0])
        raise DatasetFormatError(
            f"{folder.annotation_where[k]}: box3d size {np.round(folder.annotation_size[k], 3).tolist()} is not "
            f"the size of {folder.annotation_tokens[k]} in {reader.dataroot} ({np.round(size[k], 3).tolist()}): "
            f"{where}"
        )


def check_images(folder: ConvertFolder, rows: np.ndarray, keyframe: Keyframe) -> None:
    """The images `rows` of one keyframe: their camera's sample_data token, size and intrinsic at convert's
    --scale must be the dataroot's; otherwise the folder was made from another dataroot (DatasetFormatError)."""
    for j in rows:
        cam = folder.cameras[folder.image_camera[j]]
        data = keyframe.cameras[cam]
        where = f"{folder.coco_files[folder.image_split[j]]}: image {int(folder.image_ids[j])}"
        if data.token != folder.image_sample_data[j]:
            raise DatasetFormatError(
                f"{where}: sample_data_token {folder.image_sample_data[j]} is not sample {keyframe.token}'s {cam} "
                f"({data.token}) in {keyframe.dataroot}"
            )
        w, h, K = output_camera(data, folder.config.scale)
        if (w, h) != tuple(int(v) for v in folder.image_size[j]) or not np.allclose(
            K, folder.image_intrinsic[j], rtol=0, atol=1e-6
        ):
            raise DatasetFormatError(
                f"{where}: size or cam_intrinsic differ from {keyframe.dataroot}'s calibration of {cam} at the "
                f"manifest's scale {folder.config.scale:g} (settings differ)"
            )


@dataclass(frozen=True, eq=False)
class Detections:
    """D detections as columns; boxes are xyxy pixels at the convert folder's resolution."""

    image_row: np.ndarray  # (D,) int64 row in ConvertFolder's image arrays
    xyxy: np.ndarray  # (D, 4) float64
    score: np.ndarray  # (D,) float64
    name: list[str]  # (D,) class name written (a detection name or an open-vocabulary name)

    def __len__(self) -> int:
        return len(self.score)


def load_detections(path: str | os.PathLike[str], folder: ConvertFolder) -> Detections:
    """A COCO results list `[{image_id, category_id, bbox [x, y, w, h], score, category_name?}]` for images of
    `folder`; the first bad entry raises CocoFormatError naming the file, the entry index and the field."""
    p = Path(path)
    dets = parse_coco_json(read_bytes(p, error=CocoFormatError, what="detections file"), p)  # NaN named below
    if not isinstance(dets, list):
        raise CocoFormatError(f"{p}: expected a JSON list of detections, found {type(dets).__name__}")
    n = len(dets)
    ids = np.zeros(n, dtype=np.int64)
    boxes = np.zeros((n, 4))
    scores = np.zeros(n)
    names: list[str] = []
    for i, d in enumerate(dets):
        problem = result_problem(i, d)  # the COCO layer's rules, in its words (as evaluate --results says it)
        if problem is not None:
            raise CocoFormatError(f"{p}{problem}")
        b = d["bbox"]
        cat = int(d["category_id"])
        if cat in folder.categories:
            names.append(folder.categories[cat][1])
        elif isinstance(d.get("category_name"), str) and d["category_name"].strip():
            names.append(detection_name(d["category_name"]))
        else:
            raise CocoFormatError(
                f"{p}[{i}].category_id: {cat!r} is not a category of {folder.path}'s COCO files "
                "(and the entry has no category_name)"
            )
        ids[i] = int(d["image_id"])  # an integral float such as 3.0 is accepted, as in evaluate
        boxes[i] = b
        scores[i] = d["score"]
    rows = folder.rows_of(ids)
    bad = np.flatnonzero(rows < 0)
    if len(bad):
        i = int(bad[0])
        raise CocoFormatError(
            f"{p}[{i}].image_id: {int(ids[i])} is not an image of the convert folder {folder.path} "
            f"(its COCO files: {', '.join(f.name for f in folder.coco_files.values())})"
        )
    xyxy = boxes.copy()
    xyxy[:, 2:] += xyxy[:, :2]
    return Detections(rows, xyxy, scores, names)


BEYOND = 0.05  # a box may reach this share of the image size past its edge (detectors clip; rounding does not)
MISMATCH_SHARE = 0.2  # more boxes than this beyond their image: the detections were made at another size


def check_detection_geometry(dets: Detections, folder: ConvertFolder, path: str | os.PathLike[str]) -> None:
    """Boxes against their image's size (the conversion's, at its --scale): UsageError when many reach past the
    image (detections made on images of another size, e.g. full-size images and a --scale 0.25 conversion); a
    warning naming those that lie wholly outside their image (no point can fall in them)."""
    n = len(dets)
    if n == 0:
        return
    wh = folder.image_size[dets.image_row].astype(np.float64)  # (D, 2)
    x1, y1, x2, y2 = dets.xyxy.T
    w, h = wh[:, 0], wh[:, 1]
    beyond = (x2 > w * (1 + BEYOND) + 1) | (y2 > h * (1 + BEYOND) + 1) | (x1 < -w * BEYOND - 1) | (y1 < -h * BEYOND - 1)
    if beyond.sum() >= 3 and beyond.mean() > MISMATCH_SHARE:
        i = int(np.flatnonzero(beyond)[0])
        factor = float(np.median(np.maximum(x2[beyond] / w[beyond], y2[beyond] / h[beyond])))
        raise UsageError(
            f"{path}: {int(beyond.sum())} of {n} boxes reach past their image (e.g. [{i}] on image "
            f"{int(folder.image_ids[dets.image_row[i]])}, {int(w[i])}x{int(h[i])} px at the conversion's --scale "
            f"{folder.config.scale:g}, reaches x {x2[i]:.0f}, y {y2[i]:.0f}; typically {factor:.2g}x the image): the "
            "detections were made on images of another size; run detect on this conversion's COCO file"
        )
    outside = (x1 >= w) | (y1 >= h) | (x2 <= 0) | (y2 <= 0)
    if outside.any():
        i = int(np.flatnonzero(outside)[0])
        warnings.warn(
            PointglipWarning(
                f"{path}: {int(outside.sum())} of {n} boxes lie wholly outside their image (first: [{i}] on image "
                f"{int(folder.image_ids[dets.image_row[i]])}, {int(w[i])}x{int(h[i])} px); no lidar point can fall "
                "in them, so they are lifted from the size prior alone"
            ),
            stacklevel=2,
        )


def check_priors_cover(priors_sizes: dict, source: str, dets: Detections) -> None:
    """UsageError when a size-priors file names none of the detected classes (names must match exactly)."""
    detected = sorted(set(dets.name))
    if not detected or any(name in priors_sizes for name in detected):
        return
    lower = {k.lower().replace("_", " "): k for k in priors_sizes}
    near = [
        f"{lower[d.lower().replace('_', ' ')]!r} for {d!r}" for d in detected if d.lower().replace("_", " ") in lower
    ]
    hint = f"; names must match exactly ({', '.join(near[:3])})" if near else ""
    raise UsageError(
        f"{source}: none of its classes ({', '.join(map(repr, sorted(priors_sizes)[:5]))}"
        f"{', ...' if len(priors_sizes) > 5 else ''}) is a detected class "
        f"({', '.join(map(repr, detected[:5]))}{', ...' if len(detected) > 5 else ''}){hint}"
    )
