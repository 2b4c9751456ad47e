"""Files of the pose stage, read and validated at the boundary (PoseInputError naming file and field) and written
atomically.

Formats: colour PNG/JPG (8-bit, RGB after reading); depth 16-bit PNG in millimetres (`depth_scale` units per metre,
default 1000; 0 = no reading) or .npy float in metres (0 or NaN = no reading); intrinsics JSON, a 3x3 list or an
object with "camera_intrinsic" / "intrinsic" / "K"; box JSON [x1, y1, x2, y2] pixels, an object with "box_xyxy",
or a COCO-results-like list of {"bbox": [x, y, w, h], "category_id", "score", "image_id"} from which the
best-scoring detection of a category is taken; mesh PLY/OBJ/STL (vertex colours optional); template .npz (arrays)
with a .ply point cloud beside it for viewers.
"""

from __future__ import annotations

import os
import warnings
import zipfile
import zlib
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import orjson

from pointglip_data.errors import PointglipWarning, PoseInputError, UsageError, require
from pointglip_data.io.atomic import atomic_path
from pointglip_data.io.jsonio import dumps_json, read_json
from pointglip_data.pose.checks import (
    check_mesh,
    check_ply_magic,
    check_template_extent,
    open3d_quiet,
)
from pointglip_data.pose.records import Template, check_intrinsic
from pointglip_data.pose.scenes import SYMMETRIES, ColoredMesh

TEMPLATE_FORMAT = "pointglip-pose-template"
TEMPLATE_VERSION = 1


def _existing(path: str | os.PathLike[str], what: str) -> Path:
    p = Path(path)
    if not p.exists():
        raise PoseInputError(f"{p}: {what} not found")
    if p.is_dir():
        raise PoseInputError(f"{p}: expected a {what} file, found a folder")
    return p


def load_color(path: str | os.PathLike[str]) -> np.ndarray:
    """A colour image (H, W, 3) uint8 RGB from PNG/JPG (grey images are expanded, alpha is dropped)."""
    p = _existing(path, "colour image")
    img = cv2.imread(str(p), cv2.IMREAD_COLOR)
    if img is None:
        raise PoseInputError(f"{p}: cannot decode the colour image (expected PNG or JPG)")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def load_depth(path: str | os.PathLike[str], depth_scale: float = 1000.0) -> np.ndarray:
    """A depth image (H, W) float32 in metres from a 16-bit PNG (`depth_scale` units per metre) or a .npy in
    metres; non-finite and non-positive values become 0 (no reading). A non-positive `depth_scale` is a usage
    error (UsageError, exit 2), whatever the file."""
    if not (np.isfinite(depth_scale) and depth_scale > 0):
        raise UsageError(
            f"--depth-scale (depth_scale) must be a positive number of units per metre, got {depth_scale:g}"
        )
    p = _existing(path, "depth image")
    if p.suffix.lower() == ".npy":
        try:
            depth = np.load(p, allow_pickle=False)
        except (ValueError, OSError) as exc:
            raise PoseInputError(f"{p}: cannot read the depth array ({exc})") from None
        if depth.ndim != 2 or not np.issubdtype(depth.dtype, np.number):
            raise PoseInputError(
                f"{p}: depth .npy must be a 2-D numeric array in metres, got {depth.dtype} {depth.shape}"
            )
        depth = depth.astype(np.float32)
    else:
        raw = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise PoseInputError(f"{p}: cannot decode the depth image (expected a 16-bit PNG or a .npy)")
        if raw.ndim != 2 or raw.dtype != np.uint16:
            raise PoseInputError(
                f"{p}: depth PNG must be single-channel 16-bit (millimetres), got {raw.dtype} with shape {raw.shape}"
            )
        depth = raw.astype(np.float32) / np.float32(depth_scale)
    depth[~np.isfinite(depth) | (depth <= 0)] = 0.0
    return depth


def load_intrinsics(path: str | os.PathLike[str]) -> np.ndarray:
    """A (3, 3) pinhole matrix from JSON: a 3x3 list, or an object with "camera_intrinsic", "intrinsic" or "K"."""
    p = _existing(path, "intrinsics file")
    data = read_json(p, error=PoseInputError, what="intrinsics file")
    where = str(p)
    if isinstance(data, dict):
        for key in ("camera_intrinsic", "intrinsic", "K"):
            if key in data:
                data, where = data[key], f"{p}: field {key!r}"
                break
        else:
            raise PoseInputError(f"{p}: expected a 3x3 list or an object with 'camera_intrinsic', 'intrinsic' or 'K'")
    return check_intrinsic(data, where)


def load_box(
    path: str | os.PathLike[str], category: int | None = None, image_id: int | None = None
) -> tuple[np.ndarray, dict[str, Any]]:
    """A box [x1, y1, x2, y2] (pixels) and where it came from.

    Accepts [x1, y1, x2, y2], {"box_xyxy": [...]}, or a COCO-results-like list of detections {"bbox": [x, y, w, h],
    "category_id", "score"[, "image_id"]}: then the best-scoring detection of `category` (required when the list
    holds several categories) and, when given, of `image_id`.
    """
    p = _existing(path, "box file")
    data = read_json(p, error=PoseInputError, what="box file")
    if isinstance(data, dict) and "box_xyxy" in data:
        data = data["box_xyxy"]
    if isinstance(data, list) and data and all(_is_number(v) for v in data):
        if len(data) != 4:
            raise PoseInputError(f"{p}: a box must be [x1, y1, x2, y2]: expected 4 numbers, got {len(data)}")
        return np.asarray(data, dtype=np.float64), {"source": "box"}
    if not isinstance(data, list):
        raise PoseInputError(f"{p}: expected [x1, y1, x2, y2], {{'box_xyxy': [...]}} or a list of COCO detections")
    if not data:
        raise PoseInputError(f"{p}: the detection list is empty")
    candidates = []
    for i, det in enumerate(data):
        if not isinstance(det, dict):
            raise PoseInputError(f"{p}: detection [{i}] is not an object")
        bbox = det.get("bbox")
        if not (isinstance(bbox, list) and len(bbox) == 4 and all(_is_number(v) for v in bbox)):
            raise PoseInputError(f"{p}: detection [{i}] field 'bbox' must be [x, y, w, h] numbers")
        if "category_id" not in det or not _is_number(det["category_id"]):
            raise PoseInputError(f"{p}: detection [{i}] has no numeric 'category_id'")
        if image_id is not None and det.get("image_id") != image_id:
            continue
        candidates.append((i, det))
    categories = sorted({int(det["category_id"]) for _, det in candidates})
    if category is None:
        if len(categories) > 1:
            raise PoseInputError(f"{p}: detections of several categories {categories}; choose one with --category")
    else:
        candidates = [(i, d) for i, d in candidates if int(d["category_id"]) == category]
    if not candidates:
        what = f"category {category}" if category is not None else "any category"
        where = f" in image {image_id}" if image_id is not None else ""
        raise PoseInputError(f"{p}: no detection of {what}{where}")
    index, best = max(candidates, key=lambda c: (float(c[1].get("score", 0.0)), -c[0]))
    x, y, w, h = (float(v) for v in best["bbox"])
    meta = {"source": "detections", "index": index, "category_id": int(best["category_id"]), "score": best.get("score")}
    return np.array([x, y, x + w, y + h]), meta


def _is_number(v: object) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v)


def load_mesh(path: str | os.PathLike[str], symmetry: str = "none") -> ColoredMesh:
    """A coloured mesh from PLY/OBJ/STL (Open3D); face colour = mean of its vertex colours, grey when uncoloured
    (with a warning: the HSV criterion then carries no information)."""
    p = _existing(path, "mesh")
    if symmetry not in SYMMETRIES:
        raise PoseInputError(f"{p}: unknown symmetry {symmetry!r} (choose {', '.join(SYMMETRIES)})")
    o3d = require("open3d", "pose")
    if p.suffix.lower() == ".ply":
        check_ply_magic(p)
    with open3d_quiet():
        mesh = o3d.io.read_triangle_mesh(str(p))
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    triangles = np.asarray(mesh.triangles, dtype=np.int64)
    vertices, triangles = check_mesh(vertices, triangles, str(p))
    if mesh.has_vertex_colors():
        face_colors = np.asarray(mesh.vertex_colors, dtype=np.float64)[triangles].mean(axis=1)
    else:
        warnings.warn(
            f"{p}: mesh has no vertex colours; using grey (the HSV criterion cannot help)",
            PointglipWarning,
            stacklevel=2,
        )
        face_colors = np.full((len(triangles), 3), 0.5)
    return ColoredMesh(p.stem, vertices, triangles, face_colors, symmetry)


def save_mesh(mesh: ColoredMesh, path: str | os.PathLike[str]) -> None:
    """Write a coloured mesh as PLY (vertex colours, unshared vertices), atomically."""
    o3d = require("open3d", "pose")
    with atomic_path(path) as tmp:
        if not o3d.io.write_triangle_mesh(str(tmp), mesh.to_open3d(), write_ascii=False):
            raise PoseInputError(f"{path}: cannot write mesh")


def load_scan(path: str | os.PathLike[str]) -> tuple[np.ndarray, np.ndarray]:
    """A coloured partial scan (points (M, 3) metres, colours (M, 3) in [0, 1]) from a PLY/PCD point cloud; points
    without a reading (NaN) are dropped, a scan without colours is grey."""
    from pointglip_data.pose.cloud import load_point_cloud

    p = _existing(path, "scan")
    cloud = load_point_cloud(p, require_color=False)
    ok = cloud.valid
    points = cloud.points[ok].astype(np.float64)
    if len(points) < 3:
        raise PoseInputError(f"{p}: scan has {len(points)} valid points (need at least 3)")
    colors = cloud.colors[ok] / 255.0 if cloud.colors is not None else np.full_like(points, 0.5)
    return points, colors


_TEMPLATE_ARRAYS = {
    "points_obj": (np.float64, 3),
    "colors": (np.float64, 3),
    "normals_obj": (np.float64, 3),
    "curvature": (np.float64, 0),
    "keypoints": (np.int64, -1),
}


def save_template(template: Template, path: str | os.PathLike[str], meta: dict[str, Any] | None = None) -> Path:
    """Write the template as `path` (.npz arrays and a JSON header) and a PLY point cloud beside it; returns the
    PLY path."""
    o3d = require("open3d", "pose")
    npz = Path(path)
    ply = npz.with_suffix(".ply")
    header = {
        "format": TEMPLATE_FORMAT,
        "version": TEMPLATE_VERSION,
        "name": template.name,
        "symmetry": template.symmetry,
        "voxel_size": template.voxel_size,
        "feature_radius": template.feature_radius,
        **(meta or {}),
    }
    with atomic_path(npz) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(
                fh,
                header=np.frombuffer(dumps_json(header, indent=False), dtype=np.uint8),
                **{name: getattr(template, name) for name in _TEMPLATE_ARRAYS},
            )
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(template.points_obj))
    cloud.colors = o3d.utility.Vector3dVector(template.colors)
    cloud.normals = o3d.utility.Vector3dVector(template.normals_obj)
    with atomic_path(ply) as tmp, open3d_quiet():
        o3d.io.write_point_cloud(str(tmp), cloud, write_ascii=False)
    return ply


def load_template(path: str | os.PathLike[str]) -> Template:
    """A template written by `save_template` (the .npz, or the .ply beside it)."""
    p = Path(path)
    if p.suffix.lower() == ".ply":
        p = p.with_suffix(".npz")
    p = _existing(p, "template (.npz)")
    if not zipfile.is_zipfile(p):
        raise PoseInputError(f"{p}: not a template .npz (not a zip archive; truncated or another kind of file?)")
    try:
        with np.load(p, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except (ValueError, OSError, EOFError, KeyError, zipfile.BadZipFile, zlib.error) as exc:
        # numpy's own messages (e.g. advice to pass allow_pickle) are not for a user holding a broken file.
        raise PoseInputError(f"{p}: not a template .npz (unreadable array: {type(exc).__name__})") from None
    try:
        header = orjson.loads(arrays.pop("header").tobytes())
    except (KeyError, ValueError):
        raise PoseInputError(f"{p}: template header missing or malformed") from None
    if header.get("format") != TEMPLATE_FORMAT:
        raise PoseInputError(f"{p}: header field 'format' is {header.get('format')!r}, expected {TEMPLATE_FORMAT!r}")
    n = None
    values = {}
    for name, (dtype, width) in _TEMPLATE_ARRAYS.items():
        if name not in arrays:
            raise PoseInputError(f"{p}: array {name!r} missing")
        arr = np.asarray(arrays[name])
        if width > 0 and (arr.ndim != 2 or arr.shape[1] != width) or width == 0 and arr.ndim != 1:
            raise PoseInputError(f"{p}: array {name!r} has shape {arr.shape}")
        if width >= 0:
            n = len(arr) if n is None else n
            if len(arr) != n:
                raise PoseInputError(f"{p}: array {name!r} has {len(arr)} rows, expected {n}")
        if not np.all(np.isfinite(arr)):
            raise PoseInputError(f"{p}: array {name!r} has non-finite values")
        values[name] = arr.astype(dtype)
    if n is None or n == 0:
        raise PoseInputError(f"{p}: template has no points")
    kp = values["keypoints"]
    if kp.ndim != 1 or len(kp) == 0 or kp.min() < 0 or kp.max() >= n:
        raise PoseInputError(f"{p}: array 'keypoints' must index the {n} points")
    symmetry = header.get("symmetry", "none")
    if symmetry not in SYMMETRIES:
        raise PoseInputError(f"{p}: header field 'symmetry' is {symmetry!r}")
    check_template_extent(values["points_obj"], f"{p}: array 'points_obj'")
    return Template(
        values["points_obj"],
        values["colors"],
        values["normals_obj"],
        values["curvature"],
        kp,
        float(header.get("voxel_size", 0.004)),
        float(header.get("feature_radius", 0.012)),
        symmetry,
        str(header.get("name", p.stem)),
    )


def save_color(path: str | os.PathLike[str], rgb: np.ndarray) -> None:
    """Write an RGB image (H, W, 3) uint8 as PNG/JPG (by suffix), atomically."""
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR)):
            raise PoseInputError(f"{path}: cannot encode image")


def save_depth_png(path: str | os.PathLike[str], depth_m: np.ndarray, depth_scale: float = 1000.0) -> None:
    """Write depth in metres as a 16-bit PNG of `depth_scale` units per metre (0 = no reading), atomically."""
    raw = np.clip(np.rint(np.nan_to_num(depth_m) * depth_scale), 0, 65535).astype(np.uint16)
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), raw):
            raise PoseInputError(f"{path}: cannot encode depth PNG")
