"""From matches to the nuScenes metrics: precision/recall curves, AP, TP errors, NDS (the devkit's algo.py rules).

`metric_data(...)` gives the devkit's DetectionMetricData for one (class, threshold): 101 recall points with the
interpolated precision, confidence and cumulative-mean TP errors; `calc_ap` / `calc_tp` and `DetectionMetrics` are
the devkit's definitions, so `summary()` is its `metrics_summary.json` (without `meta`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pointglip_data.evaluate3d.config import NAN_TP_METRICS, TP_METRICS, DetectionConfig

NELEM = 101  # recall points 0, 0.01, ..., 1


@dataclass(frozen=True, eq=False)
class MetricData:
    """The devkit's DetectionMetricData: (101,) arrays over recall 0..1."""

    recall: np.ndarray
    precision: np.ndarray
    confidence: np.ndarray
    trans_err: np.ndarray
    vel_err: np.ndarray
    scale_err: np.ndarray
    orient_err: np.ndarray
    attr_err: np.ndarray

    @classmethod
    def no_predictions(cls) -> MetricData:
        ones = np.ones(NELEM)
        return cls(np.linspace(0, 1, NELEM), np.zeros(NELEM), np.zeros(NELEM), ones, ones, ones, ones, ones)

    @property
    def max_recall_ind(self) -> int:
        nz = np.flatnonzero(self.confidence)
        return int(nz[-1]) if len(nz) else 0

    def serialize(self) -> dict[str, list[float]]:
        keys = ("recall", "precision", "confidence", "trans_err", "vel_err", "scale_err", "orient_err", "attr_err")
        return {k: getattr(self, k).tolist() for k in keys}


def cummean(x: np.ndarray) -> np.ndarray:
    """Cumulative mean ignoring NaNs; all-NaN -> ones (the error counts as 1)."""
    if np.isnan(x).all():
        return np.ones(len(x))
    sums = np.nancumsum(x.astype(float))
    counts = np.cumsum(~np.isnan(x))
    return np.divide(sums, counts, out=np.zeros_like(sums), where=counts != 0)


def metric_data(is_tp: np.ndarray, conf: np.ndarray, npos: int, errors: dict[str, np.ndarray]) -> MetricData:
    """One (class, threshold) from predictions in processing order: `is_tp` (P,), `conf` (P,) scores, `npos` GT boxes;
    `errors[name]` (T,) the TP errors of the T matches in the same order."""
    if npos == 0 or not is_tp.any():
        return MetricData.no_predictions()
    tp = np.cumsum(is_tp).astype(float)
    fp = np.cumsum(~is_tp).astype(float)
    prec = tp / (fp + tp)
    rec = tp / float(npos)
    rec_interp = np.linspace(0, 1, NELEM)
    prec = np.interp(rec_interp, rec, prec, right=0)
    conf_i = np.interp(rec_interp, rec, conf, right=0)
    match_conf = conf[is_tp]
    resampled = {}
    for name in TP_METRICS:
        tmp = cummean(errors[name])
        resampled[name] = np.interp(conf_i[::-1], match_conf[::-1], tmp[::-1])[::-1]
    return MetricData(rec_interp, prec, conf_i, **resampled)


def calc_ap(md: MetricData, min_recall: float, min_precision: float) -> float:
    """Mean precision above min_recall, less min_precision, clipped at 0, normalised by 1 - min_precision."""
    prec = np.copy(md.precision)[round(100 * min_recall) + 1 :]
    prec -= min_precision
    prec[prec < 0] = 0
    return float(np.mean(prec)) / (1.0 - min_precision)


def calc_tp(md: MetricData, min_recall: float, metric_name: str) -> float:
    """Mean TP error between min_recall (exclusive) and the highest recall reached; 1 if that range is empty."""
    first = round(100 * min_recall) + 1
    last = md.max_recall_ind
    if last < first:
        return 1.0
    return float(np.mean(getattr(md, metric_name)[first : last + 1]))


@dataclass
class DetectionMetrics:
    """Per-class APs and TP errors, and the summaries the devkit derives from them."""

    cfg: DetectionConfig
    label_aps: dict[str, dict[float, float]] = field(default_factory=dict)
    label_tp_errors: dict[str, dict[str, float]] = field(default_factory=dict)
    eval_time: float | None = None

    @property
    def mean_dist_aps(self) -> dict[str, float]:
        return {name: float(np.mean(list(d.values()))) for name, d in self.label_aps.items()}

    @property
    def mean_ap(self) -> float:
        return float(np.mean(list(self.mean_dist_aps.values())))

    @property
    def tp_errors(self) -> dict[str, float]:
        out = {}
        for metric in TP_METRICS:
            vals = [self.label_tp_errors[name][metric] for name in self.cfg.class_names]
            out[metric] = float(np.nanmean(vals))
        return out

    @property
    def tp_scores(self) -> dict[str, float]:
        return {m: max(0.0, 1.0 - e) for m, e in self.tp_errors.items()}

    @property
    def nd_score(self) -> float:
        total = float(self.cfg.mean_ap_weight * self.mean_ap + np.sum(list(self.tp_scores.values())))
        return total / float(self.cfg.mean_ap_weight + len(self.tp_scores))

    def serialize(self) -> dict:
        """The devkit's `DetectionMetrics.serialize()`: keys, order and values of metrics_summary.json."""
        return {
            "label_aps": {k: dict(v) for k, v in self.label_aps.items()},
            "mean_dist_aps": self.mean_dist_aps,
            "mean_ap": self.mean_ap,
            "label_tp_errors": {k: dict(v) for k, v in self.label_tp_errors.items()},
            "tp_errors": self.tp_errors,
            "tp_scores": self.tp_scores,
            "nd_score": self.nd_score,
            "eval_time": self.eval_time,
            "cfg": self.cfg.serialize(),
        }


def summarise(md_list: dict[tuple[str, float], MetricData], cfg: DetectionConfig) -> DetectionMetrics:
    """APs per (class, threshold) and TP errors per class at dist_th_tp, with the NaN rules for cones and barriers."""
    metrics = DetectionMetrics(cfg)
    for name in cfg.class_names:
        metrics.label_aps[name] = {
            th: calc_ap(md_list[(name, th)], cfg.min_recall, cfg.min_precision) for th in cfg.dist_ths
        }
        md = md_list[(name, cfg.dist_th_tp)]
        metrics.label_tp_errors[name] = {
            m: (np.nan if (name, m) in NAN_TP_METRICS else calc_tp(md, cfg.min_recall, m)) for m in TP_METRICS
        }
    return metrics
