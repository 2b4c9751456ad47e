"""Pose errors: position, symmetry-aware rotation, ADD-S and the success criterion of the benchmark."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from pointglip_data.pose.rotations import axis_angle_between, rotation_angle

SUCCESS_POSITION_M = 0.01
SUCCESS_ROTATION_RAD = 0.2
ADDS_DIAMETER_FRACTION = 0.1


def rotation_error(rot_est: np.ndarray, rot_gt: np.ndarray, symmetry: str = "none") -> float:
    """Angle in radians between two object rotations (3, 3), modulo the object's symmetry: "none" (full relative
    rotation), "axis_z" (angle between the z axes) or "axis_z_flip" (z and -z count as equal)."""
    if symmetry == "none":
        return float(rotation_angle(rot_est, rot_gt))
    return float(axis_angle_between(rot_est[:, 2], rot_gt[:, 2], flip_symmetric=symmetry == "axis_z_flip"))


def add_s(model_points_obj: np.ndarray, T_est: np.ndarray, T_gt: np.ndarray) -> float:
    """ADD-S (metres): mean over model points (N, 3) under the true pose of the distance to the nearest model point
    under the estimated pose (Hinterstoisser et al. 2012, symmetric variant)."""
    est = model_points_obj @ T_est[:3, :3].T + T_est[:3, 3]
    gt = model_points_obj @ T_gt[:3, :3].T + T_gt[:3, 3]
    dist, _ = cKDTree(est).query(gt)
    return float(dist.mean())


@dataclass(frozen=True)
class PoseErrors:
    """Errors of one estimate: position (m), rotation (rad, symmetry-aware), ADD-S (m) and the pass flags."""

    position_m: float
    rotation_rad: float
    add_s_m: float
    add_s_ok: bool
    success: bool


def pose_errors(
    T_est: np.ndarray, T_gt: np.ndarray, model_points_obj: np.ndarray, symmetry: str, diameter_m: float
) -> PoseErrors:
    """All errors of T_est against T_gt (4x4, T_cam_from_obj); ADD-S passes below 10 % of the diameter, success is
    position < 1 cm and rotation < 0.2 rad."""
    pos = float(np.linalg.norm(T_est[:3, 3] - T_gt[:3, 3]))
    rot = rotation_error(T_est[:3, :3], T_gt[:3, :3], symmetry)
    adds = add_s(model_points_obj, T_est, T_gt)
    return PoseErrors(
        pos,
        rot,
        adds,
        adds < ADDS_DIAMETER_FRACTION * diameter_m,
        pos < SUCCESS_POSITION_M and rot < SUCCESS_ROTATION_RAD,
    )
