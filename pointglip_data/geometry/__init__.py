"""Frames and cameras: rigid transforms, quaternions, projection and 3D boxes. Pure functions on arrays; no I/O.

Conventions: quaternions are (w, x, y, z) like nuScenes and pyquaternion; a 4x4 `T_a_from_b` maps homogeneous
points in frame b to frame a, so chains read left to right; geometry is float64.
"""

from pointglip_data.geometry.boxes3d import box_corners, points_in_boxes
from pointglip_data.geometry.projection import project_points
from pointglip_data.geometry.transforms import (
    apply_transform,
    invert_transform,
    make_transform,
    matrix_to_quaternion,
    normalize_quaternions,
    quaternion_multiply,
    quaternion_to_matrix,
    yaw_to_quaternion,
)

__all__ = [
    "apply_transform",
    "box_corners",
    "invert_transform",
    "make_transform",
    "matrix_to_quaternion",
    "normalize_quaternions",
    "points_in_boxes",
    "project_points",
    "quaternion_multiply",
    "quaternion_to_matrix",
    "yaw_to_quaternion",
]
