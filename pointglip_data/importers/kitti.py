"""KITTI object benchmark -> a nuScenes-format dataroot (`v1.0-kitti`), one scene of one keyframe per frame.

Layout read: `SRC/{training,testing}/{velodyne,calib[,label_2][,image_2]}/ID.*` (SRC may also be `training/`).

Frames, as KITTI defines them (the object development kit's readme):
- velodyne: x forward, y left, z up, at the HDL-64E. The ego frame of the import is the velodyne frame moved down
  by `VELODYNE_HEIGHT_M` (1.73 m, KITTI's setup), so z = 0 is the ground under the sensor as in nuScenes' ego
  frame; LIDAR_TOP's calibrated sensor is that shift. The ego pose is the identity (KITTI frames have no pose).
- rectified camera 0: `x_rect = R0_rect @ Tr_velo_to_cam @ x_velo`; camera 2 (image_2, the labels' camera) is
  the rectified frame shifted by `K2^-1 P2[:, 3]`, with intrinsic `P2[:, :3]`.
- label_2: `type truncated occluded alpha x1 y1 x2 y2 h w l x y z rotation_y`, (x, y, z) the bottom centre in the
  rectified frame (y points down) and rotation_y the heading about its y axis. The nuScenes box is centred at
  (x, y - h/2, z) moved to the ego frame, size (w, l, h), yaw from the heading vector (cos ry, 0, -sin ry) moved
  to the ego frame. `occluded` 0/1/2 becomes visibility v80-100 / v60-80 / v0-40 (3, unknown: ""); `truncated`,
  `alpha` and the 2D box have no place in the tables and are dropped; DontCare rows are regions, not objects:
  dropped. Cyclist gets the attribute cycle.with_rider (its KITTI box holds bicycle and rider).
- rings: KITTI stores none, but its files keep the scanner's order, one laser pass after another
  (`rings_from_scan_order`); a file that does not is given `rings_from_elevation`'s estimate (convert's `--rings
  elevation`, 64 beams), which agrees with the scan order on only 13% of the fixture's points (docs/import.md).
"""

from __future__ import annotations

import os
import struct
from pathlib import Path
from typing import Any

import numpy as np

from pointglip_data.convert.densify import rings_from_elevation
from pointglip_data.errors import DatasetFormatError
from pointglip_data.geometry.transforms import invert_transform, yaw_to_quaternion
from pointglip_data.importers.settings import ImportSettings, map_category
from pointglip_data.importers.writer import SourceBoxes, SourceFrame, SourceLog, SourceSensor, write_dataroot
from pointglip_data.nuscenes.records import LIDAR

VERSION = "v1.0-kitti"
CAMERA = "CAM_IMAGE_2"
VELODYNE_HEIGHT_M = 1.73
NUM_RINGS = 64  # the HDL-64E's beams
DEFAULT_IMAGE_SIZE = (1242, 375)  # image_2's usual size, used when the image is not in the source
FRAME_PERIOD_US = 100_000  # KITTI frames carry no time: frame i of a split is at i * 0.1 s

CATEGORY_MAP: dict[str, str] = {
    "Car": "vehicle.car",
    "Van": "vehicle.car",
    "Truck": "vehicle.truck",
    "Pedestrian": "human.pedestrian.adult",
    "Person_sitting": "human.pedestrian.adult",
    "Cyclist": "vehicle.bicycle",
    "Tram": "vehicle.railed",
    "Misc": "movable_object.misc",
}
ATTRIBUTES: dict[str, tuple[str, ...]] = {
    "Cyclist": ("cycle.with_rider",),
    "Person_sitting": ("pedestrian.sitting_lying_down",),
}
OCCLUSION_VISIBILITY = {0: "v80-100", 1: "v60-80", 2: "v0-40", 3: ""}
DONT_CARE = "DontCare"


def read_calib(path: Path) -> dict[str, np.ndarray]:
    """P2 (3, 4), R0_rect (3, 3) and Tr_velo_to_cam (3, 4) from a calib file (the raw names R_rect, Tr_velo_cam too)."""
    if not path.is_file():
        raise DatasetFormatError(f"{path}: calibration file is missing")
    values: dict[str, np.ndarray] = {}
    for n, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
        key, sep, rest = line.partition(":")
        if not sep or not rest.strip():
            continue
        try:
            values[key.strip()] = np.array([float(v) for v in rest.split()], dtype=np.float64)
        except ValueError:
            raise DatasetFormatError(f"{path}: line {n} ('{key.strip()}') holds a value that is not a number") from None
    out = {}
    for name, alias, size in (("P2", "P2", 12), ("R0_rect", "R_rect", 9), ("Tr_velo_to_cam", "Tr_velo_cam", 12)):
        got = values.get(name, values.get(alias))
        if got is None:
            raise DatasetFormatError(f"{path}: calibration '{name}' is missing")
        if got.size != size or not np.isfinite(got).all():
            raise DatasetFormatError(f"{path}: calibration '{name}' must hold {size} finite numbers, got {got.size}")
        out[name] = got.reshape(3, -1)
    return out


def T_rect_from_velo(calib: dict[str, np.ndarray]) -> np.ndarray:
    """4x4 `R0_rect @ Tr_velo_to_cam` (KITTI's, very nearly rigid)."""
    R0 = np.eye(4)
    R0[:3, :3] = calib["R0_rect"]
    Tr = np.eye(4)
    Tr[:3, :] = calib["Tr_velo_to_cam"]
    return R0 @ Tr


def nearest_rigid(T: np.ndarray) -> np.ndarray:
    """The rigid transform nearest a 4x4 `T` (its rotation part projected on SO(3) by SVD)."""
    U, _, Vt = np.linalg.svd(T[:3, :3])
    out = np.eye(4)
    out[:3, :3] = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    out[:3, 3] = T[:3, 3]
    return out


def T_ego_from_velo() -> np.ndarray:
    T = np.eye(4)
    T[2, 3] = VELODYNE_HEIGHT_M
    return T


def rings_from_scan_order(points_xyz: np.ndarray, num_rings: int = NUM_RINGS) -> np.ndarray | None:
    """Ring index (N,) int64 from the order of a KITTI velodyne file, or None when the order is not a scan's.

    KITTI keeps the scanner's order: one laser's points after another, each sweeping the azimuth from -180 to
    180 degrees (the first pass starts mid-turn). A new ring starts wherever the azimuth wraps from the back-left to
    the back-right quadrant; the file is taken as scan-ordered when that gives `num_rings` +- 2 passes whose median
    elevations fall from one pass to the next.
    """
    xyz = np.asarray(points_xyz, dtype=np.float64)
    if len(xyz) < 2:
        return None
    az = np.arctan2(xyz[:, 1], xyz[:, 0])
    wrap = (az[:-1] > 0.5 * np.pi) & (az[1:] < -0.5 * np.pi)
    ring = np.concatenate([[0], np.cumsum(wrap)]).astype(np.int64)
    passes = int(ring[-1]) + 1
    if abs(passes - num_rings) > 2:
        return None
    el = np.arctan2(xyz[:, 2], np.hypot(xyz[:, 0], xyz[:, 1]))
    order = np.argsort(ring, kind="stable")
    starts = np.searchsorted(ring[order], np.arange(passes))
    medians = np.array([np.median(el[order[a:b]]) for a, b in zip(starts, [*starts[1:], len(ring)])])
    if not (np.diff(medians) < 0).all():
        return None
    return ring


def read_velodyne(path: Path) -> np.ndarray:
    """A velodyne .bin as (N, 5) float32 in the velodyne frame: x, y, z, reflectance (0-1), ring (from the scan
    order, else estimated from elevation by convert's `rings_from_elevation`)."""
    if not path.is_file():
        raise DatasetFormatError(f"{path}: lidar file is missing")
    raw = path.read_bytes()
    if len(raw) % 16 or not raw:
        raise DatasetFormatError(f"{path}: size {len(raw)} bytes is not a non-zero multiple of 16 (4 float32 a point)")
    pts = np.frombuffer(raw, dtype="<f4").reshape(-1, 4)
    finite = np.isfinite(pts).all(axis=1)
    if not finite.all():
        row = int(np.flatnonzero(~finite)[0])
        raise DatasetFormatError(f"{path}: point {row} has a non-finite value {pts[row].tolist()}")
    out = np.empty((len(pts), 5), dtype=np.float32)
    out[:, :4] = pts
    rings = rings_from_scan_order(pts[:, :3])
    out[:, 4] = rings if rings is not None else rings_from_elevation(pts[:, :3], NUM_RINGS)
    return out


def read_labels(path: Path, T_ego_from_rect: np.ndarray, settings: ImportSettings) -> SourceBoxes:
    """The objects of a label_2 file (DontCare dropped) as SourceBoxes in the ego frame."""
    if not path.is_file():
        raise DatasetFormatError(f"{path}: label file is missing")
    rows: list[list[str]] = []
    for n, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
        f = line.split()
        if not f or f[0] == DONT_CARE:
            continue
        if len(f) not in (15, 16):
            raise DatasetFormatError(f"{path}: line {n} has {len(f)} fields (15 expected: type ... rotation_y)")
        rows.append([str(n), *f])
    try:
        num = np.array([[float(v) for v in r[2:16]] for r in rows], dtype=np.float64).reshape(-1, 14)
    except ValueError:
        raise DatasetFormatError(f"{path}: a label field is not a number") from None
    lines = [r[0] for r in rows]
    hwl, xyz, ry = num[:, 7:10], num[:, 10:13], num[:, 13]
    bad = np.flatnonzero(~(np.isfinite(hwl).all(axis=1) & (hwl > 0).all(axis=1)))
    if bad.size:
        i = int(bad[0])
        raise DatasetFormatError(f"{path}: line {lines[i]} has a non-positive size (h, w, l {hwl[i].tolist()})")
    if not (np.isfinite(xyz).all() and np.isfinite(ry).all()):
        raise DatasetFormatError(f"{path}: a label's location or rotation_y is not finite")
    types = [r[1] for r in rows]
    cats = tuple(map_category(t, CATEGORY_MAP, settings, f"{path}: line {ln}") for t, ln in zip(types, lines))
    center_rect = xyz - np.c_[np.zeros(len(xyz)), hwl[:, 0] / 2, np.zeros(len(xyz))]
    center_ego = center_rect @ T_ego_from_rect[:3, :3].T + T_ego_from_rect[:3, 3]
    heading_rect = np.stack([np.cos(ry), np.zeros_like(ry), -np.sin(ry)], axis=1)
    heading_ego = heading_rect @ T_ego_from_rect[:3, :3].T
    yaw = np.arctan2(heading_ego[:, 1], heading_ego[:, 0])
    occluded = num[:, 1].astype(np.int64)
    return SourceBoxes(
        track_ids=tuple(f"line{ln}" for ln in lines),
        categories=cats,
        center_ego=center_ego,
        size_wlh=hwl[:, [1, 2, 0]],
        rotation_ego=yaw_to_quaternion(yaw).reshape(-1, 4),
        visibility=tuple(OCCLUSION_VISIBILITY.get(int(o), "") for o in occluded),
        attributes=tuple(ATTRIBUTES.get(t, ()) for t in types),
    )


def png_size(path: Path) -> tuple[int, int]:
    """(width, height) from a PNG's header."""
    head = path.read_bytes()[:24]
    if len(head) < 24 or head[:8] != b"\x89PNG\r\n\x1a\n":
        raise DatasetFormatError(f"{path}: not a PNG image")
    width, height = struct.unpack(">II", head[16:24])
    return int(width), int(height)


def read_frame(split_dir: Path, frame_id: str, index: int, settings: ImportSettings) -> SourceLog:
    """Frame `frame_id` of a KITTI split folder as a one-keyframe SourceLog."""
    calib = read_calib(split_dir / "calib" / f"{frame_id}.txt")
    T_rect_velo = T_rect_from_velo(calib)
    T_ego_velo = T_ego_from_velo()
    T_ego_rect = T_ego_velo @ np.linalg.inv(T_rect_velo)  # exact inverse: label centres follow KITTI's own chain
    P2 = calib["P2"]
    K = P2[:, :3].copy()
    T_cam2_from_rect = np.eye(4)
    T_cam2_from_rect[:3, 3] = np.linalg.solve(K, P2[:, 3])
    T_ego_cam2 = nearest_rigid(T_ego_rect @ invert_transform(T_cam2_from_rect))
    image = split_dir / "image_2" / f"{frame_id}.png"
    images: dict[str, tuple[int, bytes, str]] = {}
    width, height = DEFAULT_IMAGE_SIZE
    ts = (index + 1) * FRAME_PERIOD_US
    if image.is_file():
        width, height = png_size(image)
        images[CAMERA] = (ts, image.read_bytes(), "png")
    sensors = (
        SourceSensor(LIDAR, "lidar", T_ego_velo),
        SourceSensor(CAMERA, "camera", T_ego_cam2, K, width, height),
    )
    label = split_dir / "label_2" / f"{frame_id}.txt"
    has_labels = (split_dir / "label_2").is_dir()
    boxes = read_labels(label, T_ego_rect, settings) if has_labels else _no_boxes()
    frame = SourceFrame(ts, np.eye(4), read_velodyne(split_dir / "velodyne" / f"{frame_id}.bin"), boxes, images)
    return SourceLog(
        name=f"kitti-{split_dir.name}-{frame_id}",
        split=split_dir.name,
        vehicle="kitti",
        location="karlsruhe",
        date_captured="unknown",
        description=f"KITTI object benchmark {split_dir.name} frame {frame_id}: {len(boxes)} labelled objects",
        sensors=sensors,
        frames=(frame,),
    )


def _no_boxes() -> SourceBoxes:
    return SourceBoxes((), (), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 4)), (), ())


def find_splits(src: Path) -> list[Path]:
    """The split folders under `src` (`training`, `testing`, or `src` itself when it holds `velodyne/`)."""
    if not src.is_dir():
        raise DatasetFormatError(f"{src}: KITTI source folder not found")
    if (src / "velodyne").is_dir() or (src / "calib").is_dir():
        return [src]
    found = [src / s for s in ("training", "testing") if (src / s).is_dir()]
    if not found:
        raise DatasetFormatError(f"{src}: no KITTI split here (expected training/ or testing/ with velodyne/, calib/)")
    return found


def frame_ids(split_dir: Path) -> list[str]:
    """The frame ids of a split: every file stem under velodyne/ and calib/ (one missing on either side fails later)."""
    ids = {p.stem for sub in ("velodyne", "calib") for p in (split_dir / sub).glob("*") if p.suffix in (".bin", ".txt")}
    if (split_dir / "label_2").is_dir():
        ids |= {p.stem for p in (split_dir / "label_2").glob("*.txt")}
    if not ids:
        raise DatasetFormatError(f"{split_dir}: no frame here (velodyne/*.bin, calib/*.txt)")
    return sorted(ids)


def import_kitti(
    src: str | os.PathLike[str], out: str | os.PathLike[str], settings: ImportSettings | None = None
) -> dict[str, Any]:
    """Import the KITTI object-benchmark frames under `src` into the dataroot `out` (tables in `v1.0-kitti`)."""
    settings = settings or ImportSettings()
    frames = [(split, frame_ids(split)) for split in find_splits(Path(src))]
    logs = (read_frame(split, fid, i, settings) for split, ids in frames for i, fid in enumerate(ids))  # one at a time
    return write_dataroot("kitti", VERSION, logs, Path(out), overwrite=settings.overwrite)
