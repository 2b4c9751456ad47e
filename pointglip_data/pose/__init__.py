"""6-DoF object pose from RGB-D by a particle filter: template building (from a mesh or from coloured scans),
segmentation in a 2D box, coherence criteria (distance, curvature, HSV), the vectorised filter, PCD point-cloud
files, synthetic benchmark scenes, metrics and baselines.

The names below are the public API; each is imported on first access (PEP 562), so `import pointglip_data.pose`
loads nothing heavy, and Open3D (the `pose` extra) is imported only by the functions that need it:

    from pointglip_data.pose import PoseConfig, PoseFilter, estimate_pose, read_pcd, frame_from_organized_cloud
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from pointglip_data.lazy import lazy_exports

# name -> module (relative to this package) that defines it
_EXPORTS = {
    # records and settings
    "RGBDFrame": "records",
    "Template": "records",
    "Segment": "records",
    "PoseEstimate": "records",
    "PoseConfig": "config",
    "TemplateSettings": "config",
    "SegmentSettings": "config",
    "LikelihoodSettings": "config",
    "FilterSettings": "config",
    # the method
    "PoseFilter": "particle_filter",
    "Particles": "particle_filter",
    "estimate_pose": "pipeline",
    "segment_object": "segment",
    "template_from_mesh": "template",
    "template_from_clouds": "template",
    "build_template": "template",
    # point clouds
    "PointCloud": "pcd",
    "read_pcd": "pcd",
    "write_pcd": "pcd",
    "load_point_cloud": "cloud",
    "frame_from_organized_cloud": "cloud",
    "intrinsics_from_organized_cloud": "cloud",
    "organized_cloud_from_frame": "cloud",
    # files
    "load_color": "io",
    "load_depth": "io",
    "load_intrinsics": "io",
    "load_box": "io",
    "load_mesh": "io",
    "load_template": "io",
    "save_template": "io",
    "estimate_to_files": "workflow",
    "template_to_file": "workflow",
    "render_to_folder": "workflow",
    "score_pose_file": "workflow",
    # evaluation
    "pose_errors": "metrics",
    "PoseErrors": "metrics",
}

__all__ = [
    "FilterSettings",
    "LikelihoodSettings",
    "Particles",
    "PointCloud",
    "PoseConfig",
    "PoseErrors",
    "PoseEstimate",
    "PoseFilter",
    "RGBDFrame",
    "Segment",
    "SegmentSettings",
    "Template",
    "TemplateSettings",
    "build_template",
    "estimate_pose",
    "estimate_to_files",
    "frame_from_organized_cloud",
    "intrinsics_from_organized_cloud",
    "load_box",
    "load_color",
    "load_depth",
    "load_intrinsics",
    "load_mesh",
    "load_point_cloud",
    "load_template",
    "organized_cloud_from_frame",
    "pose_errors",
    "read_pcd",
    "render_to_folder",
    "save_template",
    "score_pose_file",
    "segment_object",
    "template_from_clouds",
    "template_from_mesh",
    "template_to_file",
    "write_pcd",
]
__getattr__, __dir__ = lazy_exports(__name__, globals(), _EXPORTS, __all__)

if TYPE_CHECKING:  # pragma: no cover - for type checkers and IDEs only
    from pointglip_data.pose.cloud import (
        frame_from_organized_cloud,
        intrinsics_from_organized_cloud,
        load_point_cloud,
        organized_cloud_from_frame,
    )
    from pointglip_data.pose.config import (
        FilterSettings,
        LikelihoodSettings,
        PoseConfig,
        SegmentSettings,
        TemplateSettings,
    )
    from pointglip_data.pose.io import (
        load_box,
        load_color,
        load_depth,
        load_intrinsics,
        load_mesh,
        load_template,
        save_template,
    )
    from pointglip_data.pose.metrics import PoseErrors, pose_errors
    from pointglip_data.pose.particle_filter import Particles, PoseFilter
    from pointglip_data.pose.pcd import PointCloud, read_pcd, write_pcd
    from pointglip_data.pose.pipeline import estimate_pose
    from pointglip_data.pose.records import PoseEstimate, RGBDFrame, Segment, Template
    from pointglip_data.pose.segment import segment_object
    from pointglip_data.pose.template import build_template, template_from_clouds, template_from_mesh
    from pointglip_data.pose.workflow import estimate_to_files, render_to_folder, score_pose_file, template_to_file
