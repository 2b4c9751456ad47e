"""The nuScenes detection evaluation: `evaluate3d(dataroot, version, results_path, split)` -> `Evaluation3D`.

The devkit's `DetectionEval` (detection_cvpr_2019) step by step, on arrays: load the split's ground truth and the
results file (which must cover exactly the split's samples), filter both (class ranges, empty GT boxes, bike racks),
match each class at each distance threshold, and reduce the matches to APs, TP errors and NDS.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pointglip_data.evaluate3d.config import CVPR_2019, DETECTION_NAMES, PI_PERIODIC_CLASSES, DetectionConfig
from pointglip_data.evaluate3d.filtering import FilterCounts, filter_boxes
from pointglip_data.evaluate3d.geometry import center_distance, quaternion_yaw, scale_iou, yaw_diff
from pointglip_data.evaluate3d.groundtruth import GroundTruth, load_ground_truth
from pointglip_data.evaluate3d.matching import greedy_match, processing_order
from pointglip_data.evaluate3d.metrics import DetectionMetrics, MetricData, metric_data, summarise
from pointglip_data.evaluate3d.results import DetectionResults, load_results
from pointglip_data.evaluate3d.splits import EvalSplit, resolve_split
from pointglip_data.io.gc import gc_paused
from pointglip_data.nuscenes.reader import open_dataset


@dataclass(frozen=True, eq=False)
class Evaluation3D:
    """Metrics, the per-(class, threshold) curves, and what was evaluated."""

    metrics: DetectionMetrics
    metric_data: dict[tuple[str, float], MetricData]
    meta: dict[str, Any]
    split: str
    num_samples: int
    gt_counts: FilterCounts
    pred_counts: FilterCounts
    gt_per_class: dict[str, int]  # after filtering
    pred_per_class: dict[str, int]  # after filtering
    open_vocabulary: dict[str, int]

    def summary(self) -> dict[str, Any]:
        """metrics_summary.json exactly as the devkit writes it (`meta` last)."""
        out = self.metrics.serialize()
        out["meta"] = dict(self.meta)
        return out

    def details(self) -> dict[str, Any]:
        """metrics_details.json as the devkit writes it: "<class>:<threshold>" -> curves."""
        return {f"{name}:{th}": md.serialize() for (name, th), md in self.metric_data.items()}


def evaluate3d(
    dataroot: str | os.PathLike[str],
    version: str,
    results: str | os.PathLike[str],
    split: str,
    *,
    config: DetectionConfig = CVPR_2019,
) -> Evaluation3D:
    """Evaluate a results file on `split` of a nuScenes-format dataroot, as the devkit's DetectionEval does."""
    reader = open_dataset(dataroot, version)
    eval_split = resolve_split(reader, split)
    with gc_paused():
        res = load_results(
            Path(results), sample_tokens=eval_split.sample_tokens, max_boxes_per_sample=config.max_boxes_per_sample
        )
        gt = load_ground_truth(reader, eval_split)
        return evaluate_arrays(gt, res, eval_split, config=config)


def evaluate_arrays(
    gt: GroundTruth, res: DetectionResults, split: EvalSplit, *, config: DetectionConfig = CVPR_2019
) -> Evaluation3D:
    """The evaluation proper on loaded arrays (`res` must hold exactly the split's samples)."""
    start = time.time()
    index = {t: i for i, t in enumerate(gt.sample_tokens)}
    pos_of_result_sample = np.array([index[t] for t in res.sample_tokens], dtype=np.int64)
    pred_sample = pos_of_result_sample[res.box_sample]
    # The devkit lists the predictions of a class in its EvalBoxes order: the results file's sample order for an
    # official split, the split's sample order for a custom one (it rebuilds the dict); ties in score depend on it.
    order = np.arange(len(res)) if split.predefined else np.argsort(pred_sample, kind="stable")
    pred_sample = pred_sample[order]
    p_xyz, p_size, p_rot = res.translation[order], res.size[order], res.rotation[order]
    p_vel, p_score, p_label = res.velocity[order], res.score[order], res.label[order]
    p_attr, p_pts = res.attribute[order], res.num_pts[order]

    gt_keep, gt_counts = filter_boxes(gt.box_sample, gt.translation, gt.label, gt.num_pts, gt, config)
    pred_keep, pred_counts = filter_boxes(pred_sample, p_xyz, p_label, p_pts, gt, config)
    g = np.flatnonzero(gt_keep)
    p = np.flatnonzero(pred_keep)
    gt_yaw = quaternion_yaw(gt.rotation[g])
    pred_yaw = quaternion_yaw(p_rot[p])

    md_list: dict[tuple[str, float], MetricData] = {}
    gt_per_class, pred_per_class = {}, {}
    for name in config.class_names:
        c = DETECTION_NAMES.index(name)
        gi = np.flatnonzero(gt.label[g] == c)  # positions in g (sample order kept)
        pi = np.flatnonzero(p_label[p] == c)  # positions in p (list order kept)
        gt_per_class[name], pred_per_class[name] = len(gi), len(pi)
        if len(gi) == 0 or len(pi) == 0:
            for th in config.dist_ths:
                md_list[(name, th)] = MetricData.no_predictions()
            continue
        gb, pb = g[gi], p[pi]
        proc = processing_order(p_score[pb])
        rank = np.empty(len(pb), dtype=np.int64)
        rank[proc] = np.arange(len(pb))
        matches = greedy_match(
            pred_sample[pb], p_xyz[pb, :2], rank, gt.box_sample[gb], gt.translation[gb, :2], config.dist_ths
        )
        conf = p_score[pb][proc]
        period = np.pi if name in PI_PERIODIC_CLASSES else 2 * np.pi
        for th, (matched, dist) in zip(config.dist_ths, matches):
            m_proc = matched[proc]
            is_tp = m_proc >= 0
            pm = proc[is_tp]  # matched predictions (index into pb) in processing order
            gm = m_proc[is_tp]  # their GT (index into gb)
            gt_attr = gt.attribute[gb[gm]]
            attr_err = np.where(gt_attr == -1, np.nan, 1.0 - (gt_attr == p_attr[pb[pm]]).astype(float))
            errors = {
                "trans_err": dist[pm],
                "vel_err": center_distance(p_vel[pb[pm]], gt.velocity[gb[gm]]),
                "scale_err": 1 - scale_iou(gt.size[gb[gm]], p_size[pb[pm]]),
                "orient_err": yaw_diff(gt_yaw[gi[gm]], pred_yaw[pi[pm]], period),
                "attr_err": attr_err,
            }
            md_list[(name, th)] = metric_data(is_tp, conf, len(gi), errors)
    metrics = summarise(md_list, config)
    metrics.eval_time = time.time() - start
    return Evaluation3D(
        metrics=metrics,
        metric_data=md_list,
        meta=res.meta,
        split=split.name,
        num_samples=len(gt.sample_tokens),
        gt_counts=gt_counts,
        pred_counts=pred_counts,
        gt_per_class=gt_per_class,
        pred_per_class=pred_per_class,
        open_vocabulary=res.open_vocabulary,
    )
