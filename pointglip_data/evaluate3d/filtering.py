"""The devkit's `filter_eval_boxes` as array masks: class range from the ego, empty GT boxes, bike racks.

Applied alike to ground truth and predictions: a box is kept when its bird's-eye distance from the ego (the sample's
LIDAR_TOP ego pose) is below its class's range, its point count is not 0 (predictions carry -1), and, for bicycles and
motorcycles, its centre is not inside a bicycle-rack annotation of the same sample.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pointglip_data.evaluate3d.config import BIKE_RACK_FILTERED, DETECTION_NAMES, DetectionConfig, TrackingConfig
from pointglip_data.evaluate3d.geometry import centres_in_boxes
from pointglip_data.evaluate3d.groundtruth import GroundTruth


@dataclass(frozen=True)
class FilterCounts:
    """Boxes left after each filter, in the devkit's order (what its verbose mode prints)."""

    total: int
    after_distance: int
    after_points: int
    after_bike_racks: int


def ego_distance(translation: np.ndarray, box_sample: np.ndarray, ego_translation: np.ndarray) -> np.ndarray:
    """(N,) bird's-eye distance of global box centres from their sample's ego position, metres."""
    e = translation[:, :2] - ego_translation[box_sample, :2]
    return np.sqrt(e[:, 0] ** 2 + e[:, 1] ** 2)


def filter_boxes(
    box_sample: np.ndarray,
    translation: np.ndarray,
    label: np.ndarray,
    num_pts: np.ndarray,
    gt: GroundTruth,
    config: DetectionConfig | TrackingConfig,
) -> tuple[np.ndarray, FilterCounts]:
    """(N,) bool mask of the boxes the evaluation keeps, and the counts after each filter (a class outside
    `config.class_range` is dropped)."""
    max_dist = np.array([config.class_range.get(name, 0.0) for name in DETECTION_NAMES], dtype=np.float64)
    dist_ok = ego_distance(translation, box_sample, gt.ego_translation) < max_dist[label]
    pts_ok = dist_ok & (num_pts != 0)
    keep = pts_ok.copy()
    cand = np.flatnonzero(pts_ok & np.isin(label, [DETECTION_NAMES.index(n) for n in BIKE_RACK_FILTERED]))
    if len(cand) and len(gt.rack_sample):
        lo = np.searchsorted(gt.rack_sample, box_sample[cand], side="left")
        hi = np.searchsorted(gt.rack_sample, box_sample[cand], side="right")
        n = hi - lo
        box_of_pair = np.repeat(cand, n)
        rack_of_pair = np.repeat(lo - np.cumsum(n) + n, n) + np.arange(n.sum())
        inside = centres_in_boxes(
            translation[box_of_pair],
            gt.rack_translation[rack_of_pair],
            gt.rack_size[rack_of_pair],
            gt.rack_rotation[rack_of_pair],
        )
        keep[box_of_pair[inside]] = False
    counts = FilterCounts(len(label), int(dist_ok.sum()), int(pts_ok.sum()), int(keep.sum()))
    return keep, counts
