"""Whole-table consistency checks: dangling tokens, non-finite geometry, quaternions, box sizes, files.

Every check is vectorised over a column. Each problem names the file, table, token and field. Quaternions within
`QUAT_NORMALISE_TOL` of unit norm are normalised in place with a warning; farther ones are errors.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pointglip_data.errors import DatasetFormatError
from pointglip_data.nuscenes.cameras import rig_cameras
from pointglip_data.nuscenes.pcd import load_pcd_bin
from pointglip_data.nuscenes.records import LIDAR
from pointglip_data.nuscenes.tables import TABLES, Table

QUAT_EXACT_TOL = 1e-6  # real nuScenes quaternions are unit to ~1e-9: silently accepted
QUAT_NORMALISE_TOL = 1e-2  # beyond this a quaternion is not a rotation that lost precision, it is wrong
# The fields whose columns `check_geometry` may change in place (near-unit quaternions normalised): the table cache
# writes these only after validation, every other column as soon as its table is parsed.
REPAIRED_FIELDS: frozenset[str] = frozenset({"rotation"})


@dataclass(frozen=True)
class Problem:
    """One finding: `level` is "error" (the data cannot be used as is) or "warning" (repaired or suspicious)."""

    level: str
    message: str

    def __str__(self) -> str:
        return self.message


def _token(table: Table, row: int) -> str:
    return table.text("token", row)


def _summarise(count: int) -> str:
    return f" (and {count - 1} more like it)" if count > 1 else ""


def _first(level: str, table: Table, rows: np.ndarray, describe, count: int | None = None) -> list[Problem]:
    """One problem for the first of `rows` (row indices of `table`), naming file, table and token; `describe(i)`
    says what is wrong with row i. Empty when `rows` is."""
    if rows.size == 0:
        return []
    i = int(rows[0])
    n = rows.size if count is None else count
    return [Problem(level, f"{table.path}: {table.name} {_token(table, i)} {describe(i)}{_summarise(n)}")]


def check_references(tables: dict[str, Table]) -> list[Problem]:
    """Every token field must point to an existing row of its table ("" allowed where the format allows it)."""
    problems: list[Problem] = []
    for name, fields in TABLES.items():
        table = tables[name]
        for f in fields:
            if f.kind not in ("ref", "refs") or f.dangling_ok or f.name not in table.columns:
                continue
            assert f.ref is not None, f"{name}.{f.name}: a token field names its table"
            target = tables[f.ref]
            if f.kind == "ref":
                values = table[f.name]
                rows = target.rows(values)
                bad = rows < 0
                if f.allow_empty:
                    bad &= values != b""
                problems += _first(
                    "error", table, np.flatnonzero(bad),
                    lambda i, f=f, values=values: f"field '{f.name}' points to a {f.ref} that does not exist ({values[i].decode()})",
                )  # fmt: skip
            else:
                lists = table[f.name]
                if len(lists.values) == 0:
                    continue
                missing = np.flatnonzero(target.rows(lists.values) < 0)
                problems += _first(
                    "error", table, lists.owners[missing],
                    lambda i, f=f, lists=lists, missing=missing: f"field '{f.name}' lists a {f.ref} that does not exist "
                    f"({lists.values[missing[0]].decode()})",
                )  # fmt: skip
    problems += _check_logs_have_maps(tables)
    return problems


def _check_logs_have_maps(tables: dict[str, Table]) -> list[Problem]:
    # The devkit maps every log to a map while indexing and fails on a log that no map lists.
    log, maps = tables["log"], tables["map"]
    listed = set(maps["log_tokens"].values.astype(str))
    missing = [i for i in range(len(log)) if log.text("token", i) not in listed]
    if not missing:
        return []
    return [
        Problem(
            "error",
            f"{maps.path}: log {_token(log, missing[0])} is listed in no map's 'log_tokens'{_summarise(len(missing))}",
        )
    ]


def check_geometry(tables: dict[str, Table]) -> list[Problem]:
    """Finite vectors, unit quaternions (repairing near-unit ones in place), positive box sizes, camera intrinsics."""
    problems: list[Problem] = []
    for name, fields in TABLES.items():
        table = tables[name]
        for f in fields:
            if f.kind not in ("vec3", "vec4", "intrinsic") or f.name not in table.columns:
                continue
            col = table[f.name]
            if len(col) == 0:  # an empty table (v1.0-test's annotations, an unlabelled import): nothing to check
                continue
            values = col.reshape(len(col), -1)
            finite = np.isfinite(values)
            if f.kind == "intrinsic":
                finite |= np.isnan(values).all(axis=1, keepdims=True)  # [] (no intrinsic) is stored as NaN
            bad = np.flatnonzero(~finite.all(axis=1))
            if bad.size:
                problems += _first(
                    "error",
                    table,
                    bad,
                    lambda i, f=f, col=col: f"field '{f.name}' has a non-finite value ({col[i].tolist()})",
                )
                continue
            if f.name == "rotation":
                assert f.name in REPAIRED_FIELDS  # repaired in place: the cache must write it after validation
                problems += _check_quaternions(table, col)
            if name == "sample_annotation" and f.name == "size":
                problems += _first(
                    "error", table, np.flatnonzero((col <= 0).any(axis=1)),
                    lambda i, col=col: f"field 'size' must be positive (width, length, height), got {col[i].tolist()}",
                )  # fmt: skip
    problems += _check_camera_intrinsics(tables)
    problems += _check_camera_sizes(tables)
    return problems


def _check_quaternions(table: Table, rot: np.ndarray) -> list[Problem]:
    norm = np.linalg.norm(rot, axis=1)
    off = np.abs(norm - 1.0)
    far = np.flatnonzero(off > QUAT_NORMALISE_TOL)
    near = np.flatnonzero((off > QUAT_EXACT_TOL) & (off <= QUAT_NORMALISE_TOL))
    problems = _first("error", table, far, lambda i: f"field 'rotation' is not a unit quaternion (norm {norm[i]:.6g})")
    problems += _first("warning", table, near, lambda i: f"field 'rotation' has norm {norm[i]:.9g}; normalised")
    rot[near] /= norm[near, None]
    return problems


def _check_camera_intrinsics(tables: dict[str, Table]) -> list[Problem]:
    cs, sensor = tables["calibrated_sensor"], tables["sensor"]
    sensor_rows = sensor.rows(cs["sensor_token"])
    camera = np.where(sensor_rows >= 0, sensor["modality"][np.maximum(sensor_rows, 0)], b"") == b"camera"
    K = cs["camera_intrinsic"]
    missing = np.isnan(K).all(axis=(1, 2))
    pinhole = (K[:, 0, 0] > 0) & (K[:, 1, 1] > 0) & (np.abs(K[:, 2, 2] - 1) < 1e-9)
    problems = _first(
        "error", cs, np.flatnonzero(camera & missing),
        lambda i: f"({sensor.text('channel', int(sensor_rows[i]))}) is a camera with no camera_intrinsic",
    )  # fmt: skip
    problems += _first(
        "error", cs, np.flatnonzero(camera & ~missing & ~pinhole),
        lambda i: f"field 'camera_intrinsic' is not a pinhole matrix (fx, fy > 0, K[2][2] = 1): {K[i].tolist()}",
    )  # fmt: skip
    return problems


def _sample_data_channels(tables: dict[str, Table]) -> tuple[np.ndarray, np.ndarray]:
    """(channel (S,) bytes, modality (S,) bytes) of every sample_data row (b"" where a token dangles)."""
    sd, cs, sensor = tables["sample_data"], tables["calibrated_sensor"], tables["sensor"]
    cs_rows = cs.rows(sd["calibrated_sensor_token"])
    sensor_rows = sensor.rows(cs["sensor_token"])
    rows = np.where(cs_rows >= 0, sensor_rows[np.maximum(cs_rows, 0)], -1)
    ok = rows >= 0
    channel = np.where(ok, sensor["channel"][np.maximum(rows, 0)], b"")
    modality = np.where(ok, sensor["modality"][np.maximum(rows, 0)], b"")
    return channel, modality


def _check_camera_sizes(tables: dict[str, Table]) -> list[Problem]:
    # convert scales every camera's intrinsic by its image size: a zero or negative size cannot be a camera image.
    sd = tables["sample_data"]
    _, modality = _sample_data_channels(tables)
    camera = modality == b"camera"
    problems: list[Problem] = []
    for f in ("width", "height"):
        col = sd[f]
        problems += _first(
            "error", sd, np.flatnonzero(camera & (col <= 0)),
            lambda i, f=f, col=col: f"field '{f}' must be positive for a camera image, got {int(col[i])}",
        )  # fmt: skip
    return problems


def check_keyframe_sensors(
    tables: dict[str, Table], *, channel: np.ndarray | None = None, sample_rows: np.ndarray | None = None
) -> list[Problem]:
    """Every sample needs a keyframe sample_data for LIDAR_TOP and each camera of the rig (the six nuScenes ones
    on nuScenes data; see `cameras.rig_cameras`): convert stops on a sample without them; `open_dataset` leaves this
    to the keyframe, so `convert --keep-going` can skip it.

    `channel` and `sample_rows` (per sample_data row: its channel, its sample row) spare the token look-ups where a
    reader has them (`NuScenesReader.sample_data_channel` / `.sample_data_sample`)."""
    sd, sample, sensor = tables["sample_data"], tables["sample"], tables["sensor"]
    cameras = rig_cameras(
        [sensor.text("channel", i) for i in range(len(sensor))],
        [sensor.text("modality", i) for i in range(len(sensor))],
    )
    if channel is None:
        channel, _ = _sample_data_channels(tables)
    if sample_rows is None:
        sample_rows = sample.rows(sd["sample_token"])
    key = sd["is_key_frame"].astype(bool) & (sample_rows >= 0)
    problems: list[Problem] = []
    for ch in (LIDAR, *cameras):
        has = np.zeros(len(sample), dtype=bool)
        has[sample_rows[key & (channel == ch.encode())]] = True
        where = "keyframe in sample_data" if ch == LIDAR else "keyframe sample_data"
        problems += _first("error", sample, np.flatnonzero(~has), lambda i, ch=ch, where=where: f"has no {ch} {where}")
    return problems


def check_keyframe_files(dataroot: Path, tables: dict[str, Table], *, deep: bool = False) -> list[Problem]:
    """The keyframe files convert reads: each LIDAR_TOP .pcd.bin exists and holds whole, non-zero points (`deep`:
    also reads every point and requires finite values, as convert does, and reads every non-keyframe sweep too,
    whose problems are one warning); missing camera images are one warning (depth maps do not need them)."""
    sd = tables["sample_data"]
    channel, modality = _sample_data_channels(tables)
    key = sd["is_key_frame"].astype(bool)
    problems: list[Problem] = []
    for row in np.flatnonzero(key & (channel == LIDAR.encode())).tolist():
        path = dataroot / sd.text("filename", row)
        why = check_lidar_file(path)
        if why is None and deep:
            try:
                load_pcd_bin(path, context=f"sample {sd.text('sample_token', row)}")
            except DatasetFormatError as exc:
                why = str(exc)
        if why:
            problems.append(Problem("error", why))
    if deep:
        problems += _check_sweep_files(dataroot, sd, np.flatnonzero(~key & (channel == LIDAR.encode())))
    missing = [
        dataroot / sd.text("filename", row)
        for row in np.flatnonzero(key & (modality == b"camera")).tolist()
        if not (dataroot / sd.text("filename", row)).exists()
    ]
    if missing:
        more = f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""
        problems.append(Problem("warning", f"{missing[0]}: camera image is missing{more}"))
    return problems


def _check_sweep_files(dataroot: Path, sd: Table, rows: np.ndarray) -> list[Problem]:
    """Every non-keyframe LIDAR_TOP sweep read as convert and lift read it with --sweeps > 1: one warning for the
    first bad one (and how many more), since a run of keyframes alone does not need them."""
    bad: list[str] = []
    for row in rows.tolist():
        path = dataroot / sd.text("filename", row)
        why = check_lidar_file(path)
        if why is None:
            try:
                load_pcd_bin(path, context=f"sweep of sample {sd.text('sample_token', row)}")
            except DatasetFormatError as exc:
                why = str(exc)
        if why:
            bad.append(why)
    if not bad:
        return []
    more = f" (and {len(bad) - 1} more)" if len(bad) > 1 else ""
    return [
        Problem(
            "warning",
            f"{bad[0]}{more}; a run that aggregates sweeps (convert --sweeps > 1, and lift of its output) stops on it",
        )
    ]


def check_lidar_file(path: Path) -> str | None:
    """Why a .pcd.bin cannot be read (missing, size not a multiple of 20 bytes, empty), or None if it can."""
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        return f"{path}: lidar file is missing"
    if size % 20:
        return f"{path}: size {size} bytes is not a multiple of 20 (5 float32 per point: x, y, z, intensity, ring)"
    if size == 0:
        return f"{path}: empty lidar sweep (0 bytes, no points)"
    return None
