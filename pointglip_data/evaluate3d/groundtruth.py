"""Ground-truth boxes of a split as arrays, built like the devkit's `load_gt` (+ `add_center_dist`), without a loop.

Per annotation of a detection class: global box, velocity by the devkit's `box_velocity` rule (centred difference
of the neighbouring annotations, NaN past 1.5 s per step or for a lone annotation), lidar + radar point count, the
attribute name ("" when none). Also per sample the ego position of its LIDAR_TOP keyframe (for class ranges) and the
bicycle racks (for bike-rack filtering).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pointglip_data.errors import DatasetFormatError
from pointglip_data.evaluate3d.config import ATTRIBUTE_NAMES, BIKE_RACK_CATEGORY, CATEGORY_TO_DETECTION, DETECTION_NAMES
from pointglip_data.evaluate3d.splits import EvalSplit
from pointglip_data.nuscenes.reader import NuScenesReader

MAX_TIME_DIFF = 1.5  # seconds between annotations used for a velocity (doubled for a centred difference)
UNKNOWN_ATTRIBUTE = 1000  # code of an attribute name outside ATTRIBUTE_NAMES: never equal to a prediction's


@dataclass(frozen=True, eq=False)
class GroundTruth:
    """M ground-truth boxes and R bicycle racks of S samples; `box_sample` / `rack_sample` index `sample_tokens`."""

    sample_tokens: tuple[str, ...]  # (S,) in the sample table's order
    ego_translation: np.ndarray  # (S, 3) float64, global position of each sample's LIDAR_TOP ego pose, metres
    box_sample: np.ndarray  # (M,) int64, ascending; within a sample, sample_annotation table order
    translation: np.ndarray  # (M, 3) float64, global, metres
    size: np.ndarray  # (M, 3) float64, (w, l, h), metres
    rotation: np.ndarray  # (M, 4) float64, (w, x, y, z), global
    velocity: np.ndarray  # (M, 2) float64, global m/s, NaN where the devkit cannot estimate it
    label: np.ndarray  # (M,) int64, index into DETECTION_NAMES
    attribute: np.ndarray  # (M,) int64, index into ATTRIBUTE_NAMES; -1 for "", UNKNOWN_ATTRIBUTE for other names
    num_pts: np.ndarray  # (M,) int64, num_lidar_pts + num_radar_pts
    rack_sample: np.ndarray  # (R,) int64
    rack_translation: np.ndarray  # (R, 3)
    rack_size: np.ndarray  # (R, 3)
    rack_rotation: np.ndarray  # (R, 4)
    instance: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))  # (M,) instance table row

    def __len__(self) -> int:
        return len(self.box_sample)


def load_ground_truth(reader: NuScenesReader, split: EvalSplit) -> GroundTruth:
    """The split's ground truth, box for box what the devkit's DetectionEval loads (before filtering)."""
    t = reader.tables
    sample, ann, inst, cat, attr = t["sample"], t["sample_annotation"], t["instance"], t["category"], t["attribute"]
    n_samples = len(sample)
    # position of each sample row in the split (-1: not in it)
    pos = np.full(n_samples, -1, dtype=np.int64)
    pos[split.sample_rows] = np.arange(len(split.sample_rows))
    ann_sample = pos[np.maximum(sample.rows(ann["sample_token"]), 0)]
    cat_names = [cat.text("name", i) for i in range(len(cat))]
    cat_label = np.array(
        [DETECTION_NAMES.index(CATEGORY_TO_DETECTION[c]) if c in CATEGORY_TO_DETECTION else -1 for c in cat_names]
        + [-1],
        dtype=np.int64,
    )
    cat_rack = np.array([c == BIKE_RACK_CATEGORY for c in cat_names] + [False], dtype=bool)
    inst_cat = cat.rows(inst["category_token"])
    ann_cat = inst_cat[inst.rows(ann["instance_token"])]  # references were checked when the dataroot was opened
    label = cat_label[ann_cat]
    in_split = ann_sample >= 0
    keep = np.flatnonzero(in_split & (label >= 0))
    keep = keep[np.argsort(ann_sample[keep], kind="stable")]
    racks = np.flatnonzero(in_split & cat_rack[ann_cat])
    racks = racks[np.argsort(ann_sample[racks], kind="stable")]

    # attribute: at most one per annotation (the devkit raises otherwise)
    lists = ann["attribute_tokens"]
    n_attr = np.diff(lists.offsets)[keep]
    if len(n_attr) and n_attr.max() > 1:
        row = int(keep[np.argmax(n_attr > 1)])
        raise DatasetFormatError(
            f"{ann.path}: sample_annotation {ann.text('token', row)} has {int(n_attr.max())} attributes; the "
            "detection evaluation allows at most one"
        )
    attr_names = [attr.text("name", i) for i in range(len(attr))]
    attr_code = np.array(
        [ATTRIBUTE_NAMES.index(a) if a in ATTRIBUTE_NAMES else UNKNOWN_ATTRIBUTE for a in attr_names], dtype=np.int64
    )
    attribute = np.full(len(keep), -1, dtype=np.int64)
    has = n_attr == 1
    if has.any():
        first = lists.values[lists.offsets[keep[has]]]
        attribute[has] = attr_code[attr.rows(first)]

    ego = _lidar_ego_translation(reader, split.sample_rows)
    return GroundTruth(
        sample_tokens=split.sample_tokens,
        ego_translation=ego,
        box_sample=ann_sample[keep],
        translation=ann["translation"][keep],
        size=ann["size"][keep],
        rotation=ann["rotation"][keep],
        velocity=_box_velocity(reader, keep),
        label=label[keep],
        attribute=attribute,
        num_pts=(ann["num_lidar_pts"][keep] + ann["num_radar_pts"][keep]).astype(np.int64),
        rack_sample=ann_sample[racks],
        rack_translation=ann["translation"][racks],
        rack_size=ann["size"][racks],
        rack_rotation=ann["rotation"][racks],
        instance=inst.rows(ann["instance_token"])[keep].astype(np.int64),
    )


def _box_velocity(reader: NuScenesReader, rows: np.ndarray) -> np.ndarray:
    """(K, 2) velocities of annotation `rows`, the devkit's `NuScenes.box_velocity(token)[:2]` vectorised."""
    t = reader.tables
    ann, sample = t["sample_annotation"], t["sample"]
    prev = ann.rows(ann["prev"][rows])
    nxt = ann.rows(ann["next"][rows])
    has_prev, has_next = prev >= 0, nxt >= 0
    first = np.where(has_prev, prev, rows)
    last = np.where(has_next, nxt, rows)
    ts = sample["timestamp"][sample.rows(ann["sample_token"])]
    pos_diff = ann["translation"][last] - ann["translation"][first]
    time_diff = 1e-6 * ts[last] - 1e-6 * ts[first]
    max_diff = np.where(has_prev & has_next, 2 * MAX_TIME_DIFF, MAX_TIME_DIFF)
    with np.errstate(divide="ignore", invalid="ignore"):
        vel = pos_diff[:, :2] / time_diff[:, None]
    vel[(~has_prev & ~has_next) | (time_diff > max_diff)] = np.nan
    return vel


def _lidar_ego_translation(reader: NuScenesReader, sample_rows: np.ndarray) -> np.ndarray:
    """(S, 3) translation of the ego pose of each sample's LIDAR_TOP keyframe sample_data (the devkit's choice)."""
    t = reader.tables
    sd, sample = t["sample_data"], t["sample"]
    cs_rows = t["calibrated_sensor"].rows(sd["calibrated_sensor_token"])
    sensor_rows = t["sensor"].rows(t["calibrated_sensor"]["sensor_token"])
    channel = t["sensor"]["channel"][sensor_rows[cs_rows]]
    sd_sample = sample.rows(sd["sample_token"])
    key = np.flatnonzero(sd["is_key_frame"] & (channel == b"LIDAR_TOP") & (sd_sample >= 0))
    lidar_of_sample = np.full(len(sample), -1, dtype=np.int64)
    lidar_of_sample[sd_sample[key]] = key  # the last keyframe row wins, as in the devkit's reverse index
    rows = lidar_of_sample[sample_rows]
    if (rows < 0).any():
        s = int(sample_rows[np.argmax(rows < 0)])
        raise DatasetFormatError(f"{sample.path}: sample {sample.text('token', s)} has no LIDAR_TOP keyframe")
    ep = t["ego_pose"].rows(sd["ego_pose_token"][rows])
    return t["ego_pose"]["translation"][ep]
