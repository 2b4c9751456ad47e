"""Lift 2D detections on convert's depth maps to oriented 3D boxes in the nuScenes detection results format.

`lift_dataset(dataroot, version, convert_folder, detections, out)` is the stage; `frustum.lift_boxes` the
per-keyframe computation; the shared geometry (ground plane, voxel clustering, rectangle fits) is in
`pointglip_data.geometry`. See docs/lift.md.
"""

from pointglip_data.lift.config import LiftConfig
from pointglip_data.lift.pipeline import LiftJob, keyframe_points, lift_dataset, run_job
from pointglip_data.lift.priors import SizePriors, load_priors_file, priors_from_coco

__all__ = [
    "LiftConfig",
    "LiftJob",
    "SizePriors",
    "keyframe_points",
    "lift_dataset",
    "load_priors_file",
    "priors_from_coco",
    "run_job",
]
