"""nuScenes `.pcd.bin` lidar files: little-endian float32 rows of (x, y, z, intensity, ring), lidar frame."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from pointglip_data.errors import DatasetFormatError
from pointglip_data.io.atomic import atomic_write_bytes

POINT_DIMS = 5
POINT_BYTES = POINT_DIMS * 4


def load_pcd_bin(path: str | os.PathLike[str], *, context: str = "") -> np.ndarray:
    """Read a sweep as (N, 5) float32: x, y, z (metres, lidar frame), intensity, ring index.

    Raises DatasetFormatError for a missing file, a size that is not a multiple of 20 bytes, or non-finite values.
    `context` (e.g. "sample 3f2a...") is added to messages so the user knows which keyframe failed.
    """
    p = Path(path)
    where = f" ({context})" if context else ""
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise DatasetFormatError(f"{p}: lidar file is missing{where}") from None
    except OSError as exc:
        raise DatasetFormatError(f"{p}: cannot read lidar file ({exc.strerror or exc}){where}") from None
    if len(raw) % POINT_BYTES:
        raise DatasetFormatError(
            f"{p}: size {len(raw)} bytes is not a multiple of {POINT_BYTES} "
            f"(5 float32 per point: x, y, z, intensity, ring){where}"
        )
    points = np.frombuffer(raw, dtype="<f4").reshape(-1, POINT_DIMS).astype(np.float32)
    if not np.isfinite(points).all():
        row = int(np.flatnonzero(~np.isfinite(points).all(axis=1))[0])
        raise DatasetFormatError(f"{p}: point {row} has a non-finite value {points[row].tolist()}{where}")
    return points


def encode_pcd_bin(points: np.ndarray) -> bytes:
    """Bytes of a `.pcd.bin` file for (N, 5) points."""
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] != POINT_DIMS:
        raise ValueError(f"points must be (N, 5), got {points.shape}")
    return np.ascontiguousarray(points, dtype="<f4").tobytes()


def write_pcd_bin(path: str | os.PathLike[str], points: np.ndarray) -> None:
    """Write (N, 5) points as a `.pcd.bin` file (atomically)."""
    atomic_write_bytes(path, encode_pcd_bin(points), fsync=False)
