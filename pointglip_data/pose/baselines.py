"""The registration baselines a user would pick instead of the particle filter, on the same segment: Open3D
point-to-plane ICP from an initial guess, and RANSAC over FPFH feature matches (global, no guess), optionally
refined by ICP. Each aligns the segment (camera frame) to the template (object frame) and returns T_cam_from_obj.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pointglip_data.errors import require
from pointglip_data.geometry.transforms import invert_transform
from pointglip_data.pose.records import Segment, Template


def _cloud(points: np.ndarray, normals: np.ndarray | None = None):
    o3d = require("open3d", "pose")
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))
    if normals is not None:
        cloud.normals = o3d.utility.Vector3dVector(np.asarray(normals, dtype=np.float64))
    return cloud


def icp_point_to_plane(
    segment: Segment,
    template: Template,
    T_cam_from_obj_init: np.ndarray,
    distance_m: float = 0.02,
    iterations: int = 50,
) -> np.ndarray:
    """Open3D point-to-plane ICP of the segment onto the template from an initial pose; returns T_cam_from_obj."""
    o3d = require("open3d", "pose")
    reg = o3d.pipelines.registration
    result = reg.registration_icp(
        _cloud(segment.points_cam),
        _cloud(template.points_obj, template.normals_obj),
        distance_m,
        invert_transform(T_cam_from_obj_init),
        reg.TransformationEstimationPointToPlane(),
        reg.ICPConvergenceCriteria(max_iteration=iterations),
    )
    return invert_transform(np.asarray(result.transformation))


@dataclass(frozen=True)
class FpfhTemplate:
    """The template downsampled with normals and FPFH features (computed once per template)."""

    cloud: object
    features: object
    voxel_size: float


def fpfh_features(points: np.ndarray, normals: np.ndarray, voxel_size: float):
    """Voxel-downsampled Open3D cloud (normals kept) and its FPFH features (radius 5 voxels)."""
    o3d = require("open3d", "pose")
    cloud = _cloud(points, normals).voxel_down_sample(voxel_size)
    feats = o3d.pipelines.registration.compute_fpfh_feature(
        cloud, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * voxel_size, max_nn=100)
    )
    return cloud, feats


def prepare_fpfh(template: Template, voxel_size: float = 0.005) -> FpfhTemplate:
    cloud, feats = fpfh_features(template.points_obj, template.normals_obj, voxel_size)
    return FpfhTemplate(cloud, feats, voxel_size)


def ransac_fpfh(segment: Segment, target: FpfhTemplate, seed: int, max_iterations: int = 100000) -> np.ndarray:
    """Global registration: RANSAC over FPFH correspondences (Open3D, seeded); returns T_cam_from_obj."""
    o3d = require("open3d", "pose")
    reg = o3d.pipelines.registration
    o3d.utility.random.seed(int(seed))
    source, source_feats = fpfh_features(segment.points_cam, segment.normals_cam, target.voxel_size)
    dist = 1.5 * target.voxel_size
    result = reg.registration_ransac_based_on_feature_matching(
        source,
        target.cloud,
        source_feats,
        target.features,
        False,
        dist,
        reg.TransformationEstimationPointToPoint(False),
        3,
        [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(dist)],
        reg.RANSACConvergenceCriteria(max_iterations, 0.999),
    )
    return invert_transform(np.asarray(result.transformation))
