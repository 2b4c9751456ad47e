"""The nuScenes tracking evaluation: `evaluate_tracking(dataroot, version, results_path, split)` -> `TrackingEvaluation`.

The devkit's `TrackingEval` (tracking_nips_2019) step by step, on arrays: the split's ground truth (evaluate3d's
loader, restricted to the 7 tracking classes, instance tokens as track ids) and the tracks file (evaluate3d's results
reader, `tracking=True`), both filtered like the detection evaluation (class ranges, boxes without points, bikes in
racks); each predicted track's score replaced by its mean over the track's kept boxes; holes in every GT and
predicted track filled by linear interpolation; then per class, at each of the 40 score thresholds that give the
recalls 0.1 ... 1 (from the MATCH scores of an accumulation with all boxes), the CLEAR-MOT accumulation
(`clearmot.accumulate`) and motmetrics' metrics; AMOTA and AMOTP average MOTAR and MOTP over the thresholds, the
others are taken at the threshold of best MOTA.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pointglip_data.evaluate3d.clearmot import ClassFrames, Events, accumulate
from pointglip_data.evaluate3d.config import (
    DETECTION_NAMES,
    NIPS_2019,
    SUMMED_TRACKING_METRICS,
    TRACKING_METRICS,
    TrackingConfig,
)
from pointglip_data.evaluate3d.filtering import FilterCounts, filter_boxes
from pointglip_data.evaluate3d.groundtruth import GroundTruth, load_ground_truth
from pointglip_data.evaluate3d.results import DetectionResults, load_results
from pointglip_data.evaluate3d.splits import EvalSplit, resolve_split
from pointglip_data.io.gc import gc_paused
from pointglip_data.nuscenes.reader import NuScenesReader, open_dataset

# per-threshold metrics of metrics_details.json (the devkit's TrackingMetricData.metrics), in a fixed order
DETAIL_METRICS: tuple[str, ...] = tuple(m for m in TRACKING_METRICS if m not in ("amota", "amotp"))
# motmetrics name -> devkit metric name, as the devkit's MOT_METRIC_MAP (the ones it stores)
_MOT_METRICS: tuple[str, ...] = (
    "gt", "tp", "motar", "mota", "motp", "faf", "mt", "ml", "fp", "fn", "ids", "frag", "recall", "tid", "lgd",
)  # fmt: skip


@dataclass(frozen=True, eq=False)
class TrackingEvaluation:
    """Per-class metric curves, label metrics, and what was evaluated."""

    config: TrackingConfig
    label_metrics: dict[str, dict[str, float]]  # metric -> class -> value
    metric_data: dict[str, dict[str, np.ndarray]]  # class -> per-threshold curves (confidence, recall_hypo, ...)
    eval_time: float
    meta: dict[str, Any]
    split: str
    num_samples: int
    num_scenes: int
    gt_counts: FilterCounts
    pred_counts: FilterCounts

    def overall(self, metric: str) -> float:
        """The devkit's `TrackingMetrics.compute_metric(metric, 'all')`: counts summed, the rest averaged (NaN-free)."""
        data = np.array(list(self.label_metrics[metric].values()), dtype=np.float64)
        if metric in SUMMED_TRACKING_METRICS:
            return float(np.nansum(data))
        if np.isnan(data).all():
            return float("nan")
        return float(np.nanmean(data))

    def summary(self) -> dict[str, Any]:
        """metrics_summary.json exactly as the devkit writes it (`meta` last)."""
        out: dict[str, Any] = {
            "label_metrics": {m: dict(v) for m, v in self.label_metrics.items()},
            "eval_time": self.eval_time,
            "cfg": self.config.serialize(),
        }
        for m in self.label_metrics:
            out[m] = self.overall(m)
        out["meta"] = dict(self.meta)
        return out

    def details(self) -> dict[str, Any]:
        """metrics_details.json: class -> {confidence, recall_hypo, <metric>: [40 values]}."""
        return {c: {k: v.tolist() for k, v in md.items()} for c, md in self.metric_data.items()}


def evaluate_tracking(
    dataroot: str | os.PathLike[str],
    version: str,
    results: str | os.PathLike[str],
    split: str,
    *,
    config: TrackingConfig = NIPS_2019,
) -> TrackingEvaluation:
    """Evaluate a tracking results file on `split` of a nuScenes-format dataroot, as the devkit's TrackingEval does."""
    reader = open_dataset(dataroot, version)
    eval_split = resolve_split(reader, split)
    with gc_paused():
        res = load_results(
            Path(results),
            sample_tokens=eval_split.sample_tokens,
            max_boxes_per_sample=config.max_boxes_per_sample,
            tracking=True,
        )
        gt = load_ground_truth(reader, eval_split)
        return evaluate_tracking_arrays(reader, gt, res, eval_split, config=config)


@dataclass(frozen=True, eq=False)
class _Frames:
    """The split's samples as frames: scene by scene, in time order."""

    frame_of_sample: np.ndarray  # (S,) int64 global frame of each split sample (GroundTruth.sample_tokens order)
    timestamp: np.ndarray  # (F,) int64 microseconds
    scene: np.ndarray  # (F,) int64


def _frames(reader: NuScenesReader, split: EvalSplit) -> _Frames:
    sample = reader.tables["sample"]
    rows = split.sample_rows
    scene = sample["scene_token"][rows]
    _, scene_idx = np.unique(scene, return_inverse=True)
    ts = sample["timestamp"][rows].astype(np.int64)
    order = np.lexsort((ts, scene_idx))
    frame = np.empty(len(rows), dtype=np.int64)
    frame[order] = np.arange(len(rows))
    return _Frames(frame, ts[order], scene_idx.astype(np.int64)[order])


def _track_means(score: np.ndarray, track: np.ndarray) -> np.ndarray:
    """(N,) mean score of each box's track, summed in list order as numpy's mean of each track's list is."""
    out = np.empty(len(score))
    if not len(score):
        return out
    order = np.argsort(track, kind="stable")
    t = track[order]
    start = np.r_[True, t[1:] != t[:-1]]
    first = np.flatnonzero(start)
    length = np.diff(np.r_[first, len(t)])
    seg = np.cumsum(start) - 1
    means = np.empty(len(first))
    for n in np.unique(length):
        which = np.flatnonzero(length == n)
        idx = first[which][:, None] + np.arange(n)[None, :]
        means[which] = np.mean(score[order][idx], axis=1)
    out[order] = means[seg]
    return out


def _interpolate(
    frame: np.ndarray, ident: np.ndarray, xy: np.ndarray, score: np.ndarray, label: np.ndarray, fr: _Frames
) -> tuple[np.ndarray, ...]:
    """The devkit's `interpolate_tracks`: boxes added in the frames a track skips, boxes of a frame in its list
    order (the frame's own boxes, then the added ones in order of their track's first box).

    Inputs in list order (frame ascending, then the frame's order); `ident` unique per scene. Returns the same
    arrays (frame, ident, xy, score, label) with the added boxes, in list order."""
    n = len(frame)
    pos = np.arange(n)
    order = np.lexsort((frame, ident))
    f_s, id_s = frame[order], ident[order]
    same = id_s[1:] == id_s[:-1]
    gap = np.flatnonzero(same & (f_s[1:] - f_s[:-1] > 1))
    left, right = order[gap], order[gap + 1]
    cnt = frame[right] - frame[left] - 1
    li = np.repeat(left, cnt)
    ri = np.repeat(right, cnt)
    nf = frame[li] + (np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt)) + 1
    ts = fr.timestamp
    rr = (ts[frame[ri]] - ts[nf]).astype(np.float64) / (ts[frame[ri]] - ts[frame[li]]).astype(np.float64)
    new_xy = (1.0 - rr)[:, None] * xy[li] + rr[:, None] * xy[ri]
    new_score = (1.0 - rr) * score[li] + rr * score[ri]
    # rank of a track: the list position of its first box
    first_pos = np.full(int(ident.max()) + 1 if n else 0, n, dtype=np.int64)
    np.minimum.at(first_pos, ident, pos)
    all_frame = np.r_[frame, nf]
    kind = np.r_[np.zeros(n, dtype=np.int64), np.ones(len(nf), dtype=np.int64)]
    within = np.r_[pos, first_pos[ident[li]]]
    final = np.lexsort((within, kind, all_frame))
    return (
        all_frame[final],
        np.r_[ident, ident[li]][final],
        np.r_[xy, new_xy][final],
        np.r_[score, new_score][final],
        np.r_[label, label[ri]][final],
    )


def _pairs(g_frame, g_xy, p_frame, p_xy, threshold: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Candidate pairs of each frame with their distance, computed as the devkit computes it (sklearn's
    `euclidean_distances`: sqrt(-2 x.y + |x|^2 + |y|^2) on the frame's matrices), kept where < threshold."""
    frames = np.intersect1d(g_frame, p_frame)
    g_lo, g_hi = np.searchsorted(g_frame, frames, "left"), np.searchsorted(g_frame, frames, "right")
    p_lo, p_hi = np.searchsorted(p_frame, frames, "left"), np.searchsorted(p_frame, frames, "right")
    gi_all, pi_all, d_all = [], [], []
    for a, b, c, d in zip(g_lo.tolist(), g_hi.tolist(), p_lo.tolist(), p_hi.tolist()):
        x, y = g_xy[a:b], p_xy[c:d]
        xx = np.einsum("ij,ij->i", x, x)[:, np.newaxis]
        yy = np.einsum("ij,ij->i", y, y)[np.newaxis, :]
        dist = -2 * (x @ y.T)
        dist += xx
        dist += yy
        np.maximum(dist, 0, out=dist)
        np.sqrt(dist, out=dist)
        i, j = np.nonzero(dist < threshold)
        gi_all.append(i + a)
        pi_all.append(j + c)
        d_all.append(dist[i, j])
    if not gi_all:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
    return np.concatenate(gi_all), np.concatenate(pi_all), np.concatenate(d_all)


def evaluate_tracking_arrays(
    reader: NuScenesReader,
    gt: GroundTruth,
    res: DetectionResults,
    split: EvalSplit,
    *,
    config: TrackingConfig = NIPS_2019,
) -> TrackingEvaluation:
    """The evaluation proper on loaded arrays (`res` a tracking file holding exactly the split's samples)."""
    start = time.time()
    fr = _frames(reader, split)
    index = {t: i for i, t in enumerate(gt.sample_tokens)}
    pos_of_result_sample = np.array([index[t] for t in res.sample_tokens], dtype=np.int64)
    pred_sample = pos_of_result_sample[res.box_sample]
    gt_keep, gt_counts = filter_boxes(gt.box_sample, gt.translation, gt.label, gt.num_pts, gt, config)
    pred_keep, pred_counts = filter_boxes(pred_sample, res.translation, res.label, res.num_pts, gt, config)

    # ground truth in list order: frame, then the sample's annotation order
    g = np.flatnonzero(gt_keep)
    g = g[np.argsort(fr.frame_of_sample[gt.box_sample[g]], kind="stable")]
    g_frame = fr.frame_of_sample[gt.box_sample[g]]
    _, g_ident = np.unique(gt.instance[g], return_inverse=True)  # instance tokens are unique per scene
    g_ident = g_ident.reshape(-1).astype(np.int64)
    gtr = _interpolate(g_frame, g_ident, gt.translation[g, :2], np.full(len(g), -1.0), gt.label[g], fr)

    # predictions in list order: frame, then the file's order within the sample
    p = np.flatnonzero(pred_keep)
    p = p[np.argsort(fr.frame_of_sample[pred_sample[p]], kind="stable")]
    p_frame = fr.frame_of_sample[pred_sample[p]]
    key = fr.scene[p_frame] * max(len(res.track_ids), 1) + res.track[p]  # a track id is per scene
    _, p_ident = np.unique(key, return_inverse=True)
    p_ident = p_ident.reshape(-1).astype(np.int64)
    p_score = _track_means(res.score[p], p_ident)
    prd = _interpolate(p_frame, p_ident, res.translation[p, :2], p_score, res.label[p], fr)

    label_metrics: dict[str, dict[str, float]] = {
        m: {c: float("nan") for c in config.class_names} for m in TRACKING_METRICS
    }
    metric_data: dict[str, dict[str, np.ndarray]] = {}
    for name in config.class_names:
        c = DETECTION_NAMES.index(name)
        gs, ps = gtr[4] == c, prd[4] == c
        g_f, g_o, g_xy = gtr[0][gs], gtr[1][gs], gtr[2][gs]
        p_f, p_h, p_xy, p_s = prd[0][ps], prd[1][ps], prd[2][ps], prd[3][ps]
        pg, pp, pd = _pairs(g_f, g_xy, p_f, p_xy, config.dist_th_tp)
        cf = ClassFrames(g_f, g_o, p_f, p_h, p_s, pg, pp, pd, len(np.unique(g_o)))
        md = _class_metric_data(cf, config)
        metric_data[name] = md
        _label_metrics(md, name, config, label_metrics)
    return TrackingEvaluation(
        config=config,
        label_metrics=label_metrics,
        metric_data=metric_data,
        eval_time=time.time() - start,
        meta=res.meta,
        split=split.name,
        num_samples=len(gt.sample_tokens),
        num_scenes=int(fr.scene.max()) + 1 if len(fr.scene) else 0,
        gt_counts=gt_counts,
        pred_counts=pred_counts,
    )


def _thresholds(cf: ClassFrames, config: TrackingConfig) -> tuple[list[float], list[float]]:
    """The devkit's `compute_thresholds`: score thresholds for the recalls min_recall..1 (high recall first)."""
    n = config.num_thresholds
    scores = accumulate(cf, None).match_scores
    if len(scores) == 0:
        return [float("nan")] * n, [float("nan")] * n
    scores = np.sort(scores)[::-1]
    rec = np.arange(1, len(scores) + 1) / len(cf.g_frame)
    rec_interp = np.linspace(config.min_recall, 1, n).round(12)
    th = np.interp(rec_interp, rec, scores, right=0)
    th[rec_interp > np.max(rec)] = np.nan
    return th.tolist()[::-1], rec_interp.tolist()[::-1]


def _metrics_of(ev: Events) -> dict[str, float]:
    """The devkit's per-threshold metrics from motmetrics' counts (its formulas, its operation order)."""
    n_obj = ev.num_objects
    recall_m = ev.num_matches / n_obj
    nominator = (ev.num_misses + ev.num_switches + ev.num_false_positives) - (1 - recall_m) * n_obj
    denominator = recall_m * n_obj
    motar = float("nan") if denominator == 0 else max(0.0, 1 - 1.0 * nominator / denominator)
    mota = max(0.0, 1.0 - (ev.num_misses + ev.num_switches + ev.num_false_positives) / n_obj)
    n_det = ev.num_matches + ev.num_switches
    return {
        "gt": n_obj,
        "tp": ev.num_matches,
        "motar": motar,
        "mota": mota,
        "motp": float("nan") if n_det == 0 else ev.distance_sum / n_det,
        "faf": ev.num_false_positives / ev.num_frames * 100,
        "mt": ev.mostly_tracked,
        "ml": ev.mostly_lost,
        "fp": ev.num_false_positives,
        "fn": ev.num_misses,
        "ids": ev.num_switches,
        "frag": ev.num_fragmentations,
        "recall": n_det / n_obj,
        "tid": ev.tid,
        "lgd": ev.lgd,
    }


def _class_metric_data(cf: ClassFrames, config: TrackingConfig) -> dict[str, np.ndarray]:
    """The devkit's `TrackingEvaluation.accumulate` for one class: 40-point curves of every metric."""
    n = config.num_thresholds
    md = {k: np.full(n, np.nan) for k in ("confidence", "recall_hypo", *DETAIL_METRICS)}
    if len(cf.g_frame) == 0:
        return md
    thresholds, recalls = _thresholds(cf, config)
    md["confidence"] = np.array(thresholds)
    md["recall_hypo"] = np.array(recalls)
    computed: list[dict[str, float]] = []
    for t, th in enumerate(thresholds):
        if np.isnan(th) or th in thresholds[:t]:
            continue
        computed.append(_metrics_of(accumulate(cf, th)))
    valid = [t for t in thresholds if not np.isnan(t)]
    n_unachieved = len(thresholds) - len(valid)
    rep = [int(np.sum(np.array(thresholds) == t)) for t in np.unique(valid)]
    for name in _MOT_METRICS:
        if not computed:
            worst = config.metric_worst[name]
            if worst == -1:
                if name == "ml":
                    worst = cf.num_objects
                elif name in ("gt", "fn"):
                    worst = len(cf.g_frame)
                else:  # fp, ids, frag
                    worst = np.nan
            md[name] = np.full(n, float(worst))
        else:
            values = np.array([m[name] for m in computed], dtype=np.float64)
            values = np.concatenate([[v] * r for v, r in zip(values, rep)])
            md[name] = np.concatenate([np.full(n_unachieved, np.nan), values])
    return md


def _label_metrics(md: dict[str, np.ndarray], name: str, config: TrackingConfig, out: dict) -> None:
    """Metrics of one class: the best-MOTA threshold's values, and AMOTA / AMOTP averaged over the thresholds."""
    if not np.all(np.isnan(md["mota"])):
        best = int(np.nanargmax(md["mota"]))
        for metric in _MOT_METRICS:
            out[metric][name] = float(md[metric][best])
    for metric, source in (("amota", "motar"), ("amotp", "motp")):
        values = np.array(md[source])
        if np.all(np.isnan(values)):
            value = np.nan
        else:
            values[np.isnan(values)] = config.metric_worst[metric]
            value = float(np.nanmean(values))
        out[metric][name] = float(value)
