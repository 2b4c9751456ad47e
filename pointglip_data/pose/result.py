"""pose.json: the record of one estimate (schemas/pose.schema.json), and reading one back as a tracking prior."""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from pointglip_data.errors import PoseInputError
from pointglip_data.geometry.transforms import matrix_to_quaternion
from pointglip_data.io.jsonio import read_json
from pointglip_data.pose.config import PoseConfig
from pointglip_data.pose.records import PoseEstimate, Segment, Template

POSE_FORMAT = "pointglip-pose"
POSE_VERSION = 1


def _round(x: Any, digits: int = 9) -> Any:
    return np.round(np.asarray(x, dtype=np.float64), digits).tolist()


def pose_record(
    estimate: PoseEstimate,
    segment: Segment,
    template: Template,
    config: PoseConfig,
    inputs: dict[str, str | None],
    box_xyxy: np.ndarray | None,
    box_source: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The pose.json object of an estimate (see schemas/pose.schema.json)."""
    T = estimate.T_cam_from_obj
    return {
        "format": POSE_FORMAT,
        "version": POSE_VERSION,
        "object": template.name,
        "inputs": inputs,
        "box_xyxy": None if box_xyxy is None else _round(box_xyxy, 3),
        "box_source": box_source,
        "pose": {
            "T_cam_from_obj": _round(T),
            "rotation_wxyz": _round(matrix_to_quaternion(T[:3, :3])),
            "translation_m": _round(T[:3, 3]),
        },
        "spread": {"translation_m": _round(estimate.spread_m), "rotation_rad": round(float(estimate.spread_rad), 9)},
        "score": round(float(estimate.score), 9),
        "segment": {k: (round(v, 3) if isinstance(v, float) else v) for k, v in segment.stats.items()},
        "filter": {"iterations": estimate.iterations, "particle_counts": list(estimate.particle_counts)},
        "timings_ms": {k: round(float(v), 3) for k, v in estimate.timings_ms.items()},
        "settings": config.to_dict(),
    }


def read_pose(path: str | os.PathLike[str]) -> np.ndarray:
    """T_cam_from_obj (4, 4) from a pose.json (e.g. the previous frame's, as a tracking prior)."""
    data = read_json(path, error=PoseInputError, what="pose file")
    try:
        T = np.asarray(data["pose"]["T_cam_from_obj"], dtype=np.float64)
    except (KeyError, TypeError, ValueError):
        raise PoseInputError(f"{path}: field 'pose.T_cam_from_obj' missing or not numbers") from None
    check_rigid(T, f"{path}: field 'pose.T_cam_from_obj'")
    return T


def check_rigid(T: np.ndarray, where: str) -> None:
    """PoseInputError naming `where` unless T (4, 4) is a finite rigid transform: an orthonormal, right-handed
    rotation block and a bottom row [0, 0, 0, 1] (a transposed matrix has the translation there)."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise PoseInputError(f"{where} must be a finite 4x4 matrix")
    if np.abs(T[3] - [0.0, 0.0, 0.0, 1.0]).max() > 1e-6:
        raise PoseInputError(
            f"{where}: the bottom row is {np.round(T[3], 6).tolist()}, not [0, 0, 0, 1] (a transposed matrix?)"
        )
    R = T[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-4 or np.linalg.det(R) < 0:
        raise PoseInputError(f"{where} does not hold a rotation (its 3x3 block is not orthonormal with det +1)")
