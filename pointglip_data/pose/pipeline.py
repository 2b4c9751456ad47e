"""One detection end to end: segment the object in the box (the 2D preprocessing), then run the particle filter."""

from __future__ import annotations

import time

import numpy as np

from pointglip_data.errors import require
from pointglip_data.pose.config import PoseConfig
from pointglip_data.pose.kernels import warm_up
from pointglip_data.pose.particle_filter import Particles, PoseFilter
from pointglip_data.pose.records import PoseEstimate, RGBDFrame, Segment
from pointglip_data.pose.segment import segment_object


def estimate_pose(
    frame: RGBDFrame,
    box_xyxy: np.ndarray | None,
    pose_filter: PoseFilter,
    rng: np.random.Generator,
    *,
    prior: Particles | None = None,
    where: str = "box",
) -> tuple[PoseEstimate, Segment]:
    """Pose of `pose_filter`'s template in `frame`. With `pose_filter.config.use_box` False (or no box) the whole
    frame is the segment (no 2D preprocessing). timings_ms (wall clock) gets "preprocess"
    (segmentation) next to the filter's entries, and "total"."""
    require("open3d", "pose")  # import before the clock starts: its first import takes about a second
    warm_up()  # the compiled kernels likewise (a no-op after the first call)
    config: PoseConfig = pose_filter.config
    use_box = config.use_box and box_xyxy is not None
    t0 = time.perf_counter()
    segment = segment_object(frame, box_xyxy if use_box else None, config.segment, rng, where, pose_filter.color_match)
    t1 = time.perf_counter()
    estimate = pose_filter.estimate(segment, rng, prior=prior, scene=not use_box)
    t2 = time.perf_counter()
    estimate.timings_ms["preprocess"] = 1000 * (t1 - t0)
    estimate.timings_ms["total"] = 1000 * (t2 - t0)
    return estimate, segment
