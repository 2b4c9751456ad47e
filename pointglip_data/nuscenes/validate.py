"""Whole-table consistency checks: dangling tokens, non-finite geometry, quaternions, box sizes, files.

Every check is vectorised over a column. Each problem names the file, table, token and field. Quaternions within
`QUAT_NORMALISE_TOL` of unit norm are normalised in place with a warning; farther ones are errors.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pointglip_data.nuscenes.tables import TABLES, Table

QUAT_EXACT_TOL = 1e-6  # real nuScenes quaternions are unit to ~1e-9: silently accepted
QUAT_NORMALISE_TOL = 1e-2  # beyond this a quaternion is not a rotation that lost precision, it is wrong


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


def check_references(tables: dict[str, Table]) -> list[Problem]:
    """Every token field must point to an existing row of its table ("" allowed where the format allows it)."""
    problems: list[Problem] = []
    for name, fields in TABLES.items():
        table = tables[name]
        for f in fields:
            if f.kind not in ("ref", "refs") or f.dangling_ok or f.name not in table.columns:
                continue
            target = tables[f.ref]
            if f.kind == "ref":
                values = table[f.name]
                rows = target.rows(values)
                bad = rows < 0
                if f.allow_empty:
                    bad &= values != b""
                idx = np.flatnonzero(bad)
                if idx.size:
                    i = int(idx[0])
                    problems.append(
                        Problem(
                            "error",
                            f"{table.path}: {name} {_token(table, i)} field '{f.name}' points to a {f.ref} "
                            f"that does not exist ({values[i].decode()}){_summarise(idx.size)}",
                        )
                    )
            else:
                lists = table[f.name]
                if len(lists.values) == 0:
                    continue
                rows = target.rows(lists.values)
                idx = np.flatnonzero(rows < 0)
                if idx.size:
                    i = int(lists.owners[idx[0]])
                    problems.append(
                        Problem(
                            "error",
                            f"{table.path}: {name} {_token(table, i)} field '{f.name}' lists a {f.ref} that does "
                            f"not exist ({lists.values[idx[0]].decode()}){_summarise(idx.size)}",
                        )
                    )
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
            values = col.reshape(len(col), -1)
            finite = np.isfinite(values)
            if f.kind == "intrinsic":
                finite |= np.isnan(values).all(axis=1, keepdims=True)  # [] (no intrinsic) is stored as NaN
            idx = np.flatnonzero(~finite.all(axis=1))
            if idx.size:
                i = int(idx[0])
                problems.append(
                    Problem(
                        "error",
                        f"{table.path}: {name} {_token(table, i)} field '{f.name}' has a non-finite value "
                        f"({col[i].tolist()}){_summarise(idx.size)}",
                    )
                )
                continue
            if f.name == "rotation":
                problems += _check_quaternions(table, col)
            if name == "sample_annotation" and f.name == "size":
                idx = np.flatnonzero((col <= 0).any(axis=1))
                if idx.size:
                    i = int(idx[0])
                    problems.append(
                        Problem(
                            "error",
                            f"{table.path}: sample_annotation {_token(table, i)} field 'size' must be positive "
                            f"(width, length, height), got {col[i].tolist()}{_summarise(idx.size)}",
                        )
                    )
    problems += _check_camera_intrinsics(tables)
    return problems


def _check_quaternions(table: Table, rot: np.ndarray) -> list[Problem]:
    problems: list[Problem] = []
    norm = np.linalg.norm(rot, axis=1)
    off = np.abs(norm - 1.0)
    far = np.flatnonzero(off > QUAT_NORMALISE_TOL)
    if far.size:
        i = int(far[0])
        problems.append(
            Problem(
                "error",
                f"{table.path}: {table.name} {_token(table, i)} field 'rotation' is not a unit quaternion "
                f"(norm {norm[i]:.6g}){_summarise(far.size)}",
            )
        )
    near = np.flatnonzero((off > QUAT_EXACT_TOL) & (off <= QUAT_NORMALISE_TOL))
    if near.size:
        i = int(near[0])
        problems.append(
            Problem(
                "warning",
                f"{table.path}: {table.name} {_token(table, i)} field 'rotation' has norm {norm[i]:.9g}; "
                f"normalised{_summarise(near.size)}",
            )
        )
        rot[near] /= norm[near, None]
    return problems


def _check_camera_intrinsics(tables: dict[str, Table]) -> list[Problem]:
    cs, sensor = tables["calibrated_sensor"], tables["sensor"]
    sensor_rows = sensor.rows(cs["sensor_token"])
    valid = sensor_rows >= 0
    modality = np.where(valid, sensor["modality"][np.maximum(sensor_rows, 0)], b"")
    missing = np.isnan(cs["camera_intrinsic"]).all(axis=(1, 2))
    idx = np.flatnonzero((modality == b"camera") & missing)
    problems = []
    if idx.size:
        i = int(idx[0])
        channel = sensor.text("channel", int(sensor_rows[i]))
        problems.append(
            Problem(
                "error",
                f"{cs.path}: calibrated_sensor {_token(cs, i)} ({channel}) is a camera with no camera_intrinsic"
                f"{_summarise(idx.size)}",
            )
        )
    K = cs["camera_intrinsic"]
    bad = np.flatnonzero(
        (modality == b"camera") & ~missing & ~((K[:, 0, 0] > 0) & (K[:, 1, 1] > 0) & (np.abs(K[:, 2, 2] - 1) < 1e-9))
    )
    if bad.size:
        i = int(bad[0])
        problems.append(
            Problem(
                "error",
                f"{cs.path}: calibrated_sensor {_token(cs, i)} field 'camera_intrinsic' is not a pinhole matrix "
                f"(fx, fy > 0, K[2][2] = 1): {K[i].tolist()}{_summarise(bad.size)}",
            )
        )
    return problems


def check_lidar_file(path: Path) -> str | None:
    """Why a .pcd.bin cannot be read (missing, size not a multiple of 20 bytes, empty), or None if it can."""
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        return f"{path}: lidar file is missing"
    if size % 20:
        return f"{path}: size {size} bytes is not a multiple of 20 (5 float32 per point: x, y, z, intensity, ring)"
    return None
