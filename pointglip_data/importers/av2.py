"""Argoverse 2 sensor dataset -> a nuScenes-format dataroot (`v1.0-av2`), read with pyarrow (no av2 package).

Layout read (the av2-api's): `[sensor/]{train,val,test}/LOG_ID/` holding `calibration/egovehicle_SE3_sensor.feather`,
`calibration/intrinsics.feather`, `city_SE3_egovehicle.feather`, `sensors/lidar/TIMESTAMP_NS.feather` and
`annotations.feather` (absent in the test split). SRC may be the dataset root, `sensor/`, a split folder or one log.

- Keyframes are the lidar sweeps present; their ego pose is the `city_SE3_egovehicle` row of the same timestamp.
- The sweep (x, y, z in the ego frame, float16) goes into the frame of the `up_lidar` (the nuScenes LIDAR_TOP's
  calibrated sensor is its extrinsic), intensity as is (0-255), `laser_number` (0-63 over both lidars) as the ring.
- Cuboids of a keyframe's timestamp become its sample_annotations: centre and quaternion from the ego frame to the
  city (global) frame, size (width, length, height), the instance token from `track_uuid`, `num_lidar_pts` counted
  in the written sweep (the devkit's points_in_box), visibility unknown (""), no attributes; cuboids of other
  timestamps are not written (the devkit's velocities come from the neighbouring keyframes' boxes).
- The 9 cameras (7 ring, 2 stereo) become calibrated sensors with their pinhole intrinsics (the radial distortion
  k1..k3 is dropped: nuScenes cameras are pinhole); an image under `sensors/cameras/NAME/` nearest the sweep is
  copied when present, otherwise the camera sample_data names a file that is not there.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from pointglip_data.errors import DatasetFormatError
from pointglip_data.geometry.transforms import invert_transform, make_transform
from pointglip_data.importers.settings import ImportSettings, map_category
from pointglip_data.importers.writer import (
    SourceBoxes,
    SourceFrame,
    SourceLog,
    SourceSensor,
    write_dataroot,
)
from pointglip_data.nuscenes.records import LIDAR

VERSION = "v1.0-av2"
LIDAR_SENSOR = "up_lidar"
CAMERA_MATCH_NS = 50_000_000  # an image counts for a sweep within 50 ms of it

# The 30 Argoverse 2 sensor-dataset classes -> nuScenes category names. Classes with no nuScenes counterpart keep a
# nuScenes-style name of their own (no detection class); docs/import.md gives the reasons.
CATEGORY_MAP: dict[str, str] = {
    "REGULAR_VEHICLE": "vehicle.car",
    "LARGE_VEHICLE": "vehicle.truck",
    "BUS": "vehicle.bus.rigid",
    "SCHOOL_BUS": "vehicle.bus.rigid",
    "ARTICULATED_BUS": "vehicle.bus.bendy",
    "BOX_TRUCK": "vehicle.truck",
    "TRUCK": "vehicle.truck",
    "TRUCK_CAB": "vehicle.truck",
    "VEHICULAR_TRAILER": "vehicle.trailer",
    "MESSAGE_BOARD_TRAILER": "vehicle.trailer",
    "TRAFFIC_LIGHT_TRAILER": "vehicle.trailer",
    "RAILED_VEHICLE": "vehicle.railed",
    "PEDESTRIAN": "human.pedestrian.adult",
    "OFFICIAL_SIGNALER": "human.pedestrian.police_officer",
    "BICYCLIST": "human.pedestrian.adult",
    "MOTORCYCLIST": "human.pedestrian.adult",
    "WHEELED_RIDER": "human.pedestrian.personal_mobility",
    "WHEELCHAIR": "human.pedestrian.wheelchair",
    "STROLLER": "human.pedestrian.stroller",
    "BICYCLE": "vehicle.bicycle",
    "MOTORCYCLE": "vehicle.motorcycle",
    "WHEELED_DEVICE": "movable_object.pushable_pullable",
    "BOLLARD": "static_object.bollard",
    "CONSTRUCTION_CONE": "movable_object.trafficcone",
    "CONSTRUCTION_BARREL": "movable_object.trafficcone",
    "SIGN": "static_object.sign",
    "STOP_SIGN": "static_object.sign",
    "MOBILE_PEDESTRIAN_CROSSING_SIGN": "movable_object.sign",
    "DOG": "animal",
    "ANIMAL": "animal",
}


def _feather(path: Path, columns: tuple[str, ...]) -> dict[str, np.ndarray]:
    """Columns of a feather file as numpy arrays; DatasetFormatError for a missing file or column."""
    import pyarrow as pa
    import pyarrow.feather as feather

    if not path.is_file():
        what = "calibration file" if path.parent.name == "calibration" else "file"
        raise DatasetFormatError(f"{path}: {what} is missing")
    try:
        table = feather.read_table(path)
    except (OSError, ValueError, pa.ArrowException) as exc:  # a damaged or foreign file
        raise DatasetFormatError(f"{path}: not a readable feather file ({exc})") from None
    missing = [c for c in columns if c not in table.column_names]
    if missing:
        raise DatasetFormatError(f"{path}: column '{missing[0]}' is missing")
    return {c: table.column(c).to_numpy(zero_copy_only=False) for c in columns}


def _poses(cols: dict[str, np.ndarray]) -> np.ndarray:
    """(K, 4, 4) transforms from feather columns qw..qz, tx_m..tz_m."""
    q = np.stack([cols[k] for k in ("qw", "qx", "qy", "qz")], axis=1).astype(np.float64)
    t = np.stack([cols[k] for k in ("tx_m", "ty_m", "tz_m")], axis=1).astype(np.float64)
    return make_transform(q, t)


_POSE = ("qw", "qx", "qy", "qz", "tx_m", "ty_m", "tz_m")


def find_logs(src: Path) -> list[Path]:
    """The log folders under `src` (itself, SPLIT/LOG or sensor/SPLIT/LOG), sorted by split and log id."""
    if not src.is_dir():
        raise DatasetFormatError(f"{src}: Argoverse 2 source folder not found")
    if (src / "calibration").is_dir() or (src / "sensors").is_dir():
        return [src]
    logs = sorted(
        {p.parent.parent for pattern in ("*/sensors/lidar", "*/*/sensors/lidar", "*/*/*/sensors/lidar") for p in src.glob(pattern)}
    )  # fmt: skip
    if not logs:
        raise DatasetFormatError(f"{src}: no Argoverse 2 log here (expected [sensor/]SPLIT/LOG_ID/sensors/lidar/)")
    return logs


def read_rig(log: Path) -> tuple[SourceSensor, ...]:
    """LIDAR_TOP (the up_lidar's extrinsic) and the cameras with their pinhole intrinsics, from `calibration/`."""
    ext_path = log / "calibration" / "egovehicle_SE3_sensor.feather"
    ext = _feather(ext_path, ("sensor_name", *_POSE))
    intr_path = log / "calibration" / "intrinsics.feather"
    intr = _feather(intr_path, ("sensor_name", "fx_px", "fy_px", "cx_px", "cy_px", "height_px", "width_px"))
    names = [str(n) for n in ext["sensor_name"]]
    T = _poses(ext)
    if LIDAR_SENSOR not in names:
        raise DatasetFormatError(f"{ext_path}: sensor '{LIDAR_SENSOR}' is missing")
    sensors = [SourceSensor(LIDAR, "lidar", T[names.index(LIDAR_SENSOR)])]
    for i, name in enumerate(str(n) for n in intr["sensor_name"]):
        if name not in names:
            raise DatasetFormatError(f"{ext_path}: camera '{name}' (in intrinsics.feather) has no extrinsic")
        K = np.array(
            [[intr["fx_px"][i], 0.0, intr["cx_px"][i]], [0.0, intr["fy_px"][i], intr["cy_px"][i]], [0.0, 0.0, 1.0]]
        )
        width, height = int(intr["width_px"][i]), int(intr["height_px"][i])
        if not (np.isfinite(K).all() and K[0, 0] > 0 and K[1, 1] > 0 and width > 0 and height > 0):
            raise DatasetFormatError(f"{intr_path}: camera '{name}' has an invalid intrinsic or image size")
        sensors.append(SourceSensor(name.upper(), "camera", T[names.index(name)], K, width, height))
    return tuple(sensors)


def read_sweep(path: Path, T_lidar_from_ego: np.ndarray) -> np.ndarray:
    """A lidar feather as (N, 5) float32 in the lidar frame: x, y, z, intensity, ring (laser_number)."""
    cols = _feather(path, ("x", "y", "z", "intensity", "laser_number"))
    xyz_ego = np.stack([cols["x"], cols["y"], cols["z"]], axis=1).astype(np.float64)
    if not np.isfinite(xyz_ego).all():
        row = int(np.flatnonzero(~np.isfinite(xyz_ego).all(axis=1))[0])
        raise DatasetFormatError(f"{path}: point {row} has a non-finite coordinate {xyz_ego[row].tolist()}")
    if len(xyz_ego) == 0:
        raise DatasetFormatError(f"{path}: empty lidar sweep (no points)")
    out = np.empty((len(xyz_ego), 5), dtype=np.float32)
    out[:, :3] = xyz_ego @ T_lidar_from_ego[:3, :3].T + T_lidar_from_ego[:3, 3]
    out[:, 3] = cols["intensity"]
    out[:, 4] = cols["laser_number"]
    return out


def boxes_at(ann: dict[str, np.ndarray], rows: np.ndarray, path: Path, settings: ImportSettings) -> SourceBoxes:
    """The cuboids `rows` of annotations.feather as SourceBoxes (ego frame)."""
    size_lwh = np.stack([ann["length_m"][rows], ann["width_m"][rows], ann["height_m"][rows]], axis=1).astype(float)
    center = np.stack([ann[k][rows] for k in ("tx_m", "ty_m", "tz_m")], axis=1).astype(np.float64)
    quat = np.stack([ann[k][rows] for k in ("qw", "qx", "qy", "qz")], axis=1).astype(np.float64)
    tracks = tuple(str(t) for t in ann["track_uuid"][rows])
    bad = np.flatnonzero(~(np.isfinite(size_lwh).all(axis=1) & (size_lwh > 0).all(axis=1)))
    if bad.size:
        i = int(bad[0])
        raise DatasetFormatError(
            f"{path}: cuboid {tracks[i]} at {int(ann['timestamp_ns'][rows[i]])} has a non-positive size "
            f"(length, width, height {size_lwh[i].tolist()})"
        )
    bad = np.flatnonzero(~(np.isfinite(center).all(axis=1) & np.isfinite(quat).all(axis=1)))
    if bad.size:
        raise DatasetFormatError(f"{path}: cuboid {tracks[int(bad[0])]} has a non-finite pose")
    cats = tuple(
        map_category(str(c), CATEGORY_MAP, settings, f"{path}: cuboid {t}")
        for c, t in zip(ann["category"][rows], tracks)
    )
    return SourceBoxes(
        track_ids=tracks,
        categories=cats,
        center_ego=center,
        size_wlh=size_lwh[:, [1, 0, 2]],
        rotation_ego=quat / np.linalg.norm(quat, axis=1, keepdims=True),
        visibility=("",) * len(rows),
        attributes=((),) * len(rows),
    )


def _camera_images(log: Path, sensors: tuple[SourceSensor, ...], ts_ns: int) -> dict[str, tuple[int, bytes, str]]:
    """channel -> (timestamp us, jpeg bytes, "jpg") of each camera's image nearest `ts_ns` (within 50 ms)."""
    out: dict[str, tuple[int, bytes, str]] = {}
    for s in sensors:
        folder = log / "sensors" / "cameras" / s.channel.lower()
        if s.modality != "camera" or not folder.is_dir():
            continue
        stamps = np.array(sorted(int(p.stem) for p in folder.glob("*.jpg") if p.stem.isdigit()), dtype=np.int64)
        if not len(stamps):
            continue
        best = int(stamps[np.argmin(np.abs(stamps - ts_ns))])
        if abs(best - ts_ns) <= CAMERA_MATCH_NS:
            out[s.channel] = (best // 1000, (folder / f"{best}.jpg").read_bytes(), "jpg")
    return out


def read_log(log: Path, settings: ImportSettings) -> SourceLog:
    """One Argoverse 2 log as a SourceLog (its sweeps as keyframes)."""
    sensors = read_rig(log)
    T_lidar_from_ego = invert_transform(sensors[0].T_ego_from_sensor)
    pose_path = log / "city_SE3_egovehicle.feather"
    poses = _feather(pose_path, ("timestamp_ns", *_POSE))
    pose_ts = poses["timestamp_ns"].astype(np.int64)
    T_city = _poses(poses)
    sweeps = sorted((log / "sensors" / "lidar").glob("*.feather"), key=lambda p: p.stem)
    if not sweeps:
        raise DatasetFormatError(f"{log / 'sensors' / 'lidar'}: lidar file is missing (no sweep *.feather)")
    ann_path = log / "annotations.feather"
    ann: dict[str, np.ndarray] | None = None
    if ann_path.exists() or log.parent.name != "test":
        ann = _feather(
            ann_path,
            ("timestamp_ns", "track_uuid", "category", "length_m", "width_m", "height_m", *_POSE),
        )
    frames = []
    for path in sweeps:
        if not path.stem.isdigit():
            raise DatasetFormatError(f"{path}: a sweep file must be named TIMESTAMP_NS.feather")
        ts_ns = int(path.stem)
        if ts_ns % 1000:
            raise DatasetFormatError(f"{path}: timestamp {ts_ns} ns is not a whole number of microseconds")
        hit = np.flatnonzero(pose_ts == ts_ns)
        if not hit.size:
            raise DatasetFormatError(f"{pose_path}: no ego pose at the sweep's timestamp {ts_ns}")
        rows = np.flatnonzero(ann["timestamp_ns"] == ts_ns) if ann is not None else np.zeros(0, dtype=np.int64)
        boxes = boxes_at(ann, rows, ann_path, settings) if ann is not None else _no_boxes()
        frames.append(
            SourceFrame(
                timestamp_us=ts_ns // 1000,
                T_global_from_ego=T_city[int(hit[0])],
                points_lidar=read_sweep(path, T_lidar_from_ego),
                boxes=boxes,
                images=_camera_images(log, sensors, ts_ns),
            )
        )
    split = log.parent.name if log.parent.name in ("train", "val", "test") else "all"
    n_boxes = sum(len(f.boxes) for f in frames)
    return SourceLog(
        name=log.name,
        split=split,
        vehicle="argoverse2",
        location="unknown",
        date_captured="unknown",
        description=f"Argoverse 2 sensor log {log.name} ({split}): {len(frames)} sweeps, {n_boxes} cuboids",
        sensors=sensors,
        frames=tuple(frames),
    )


def _no_boxes() -> SourceBoxes:
    return SourceBoxes((), (), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 4)), (), ())


def import_av2(
    src: str | os.PathLike[str], out: str | os.PathLike[str], settings: ImportSettings | None = None
) -> dict[str, Any]:
    """Import the Argoverse 2 logs under `src` into the nuScenes-format dataroot `out` (tables in `v1.0-av2`)."""
    settings = settings or ImportSettings()
    paths = find_logs(Path(src))
    logs = (read_log(p, settings) for p in paths)  # read and written one log at a time
    return write_dataroot("av2", VERSION, logs, Path(out), overwrite=settings.overwrite)
