"""COCOeval.summarize: the 12 bbox statistics, looked up exactly as pycocotools looks them up.

pycocotools finds the max_dets and area columns of each statistic *by value* (`maxDets == 100`, label == "small")
and the IoU rows by float equality (`0.5 == iouThrs`). So with max_dets (10, 50, 200) the first statistic ("AP at
maxDets=100") is -1, and with IoU thresholds lacking 0.75 AP75 is -1. This is kept on purpose (identical numbers);
docs/evaluate.md explains it.
"""

from __future__ import annotations

import numpy as np

STAT_NAMES: tuple[str, ...] = (
    "AP", "AP50", "AP75", "AP_small", "AP_medium", "AP_large",
    "AR1", "AR10", "AR100", "AR_small", "AR_medium", "AR_large",
)  # fmt: skip


def summary_stats(
    precision: np.ndarray,
    recall: np.ndarray,
    iou_thresholds: np.ndarray,
    area_labels: tuple[str, ...],
    max_dets: tuple[int, ...],
) -> np.ndarray:
    """(12,) float64 statistics in pycocotools' order (see STAT_NAMES); -1 where nothing is defined.

    precision: (T, R, K, A, M); recall: (T, K, A, M); pass a K-slice (k:k+1) for one category's values.
    """

    def stat(ap: bool, iou: float | None = None, area: str = "all", max_det: int = 100) -> float:
        aind = [i for i, label in enumerate(area_labels) if label == area]
        mind = [i for i, m in enumerate(max_dets) if m == max_det]
        s = precision if ap else recall
        if iou is not None:
            s = s[np.where(iou == iou_thresholds)[0]]
        s = s[:, :, :, aind, mind] if ap else s[:, :, aind, mind]
        defined = s[s > -1]
        return -1.0 if defined.size == 0 else float(np.mean(defined))

    m0, m1, m2 = max_dets[0], max_dets[1], max_dets[2]
    return np.array([
        stat(True),
        stat(True, iou=0.5, max_det=m2),
        stat(True, iou=0.75, max_det=m2),
        stat(True, area="small", max_det=m2),
        stat(True, area="medium", max_det=m2),
        stat(True, area="large", max_det=m2),
        stat(False, max_det=m0),
        stat(False, max_det=m1),
        stat(False, max_det=m2),
        stat(False, area="small", max_det=m2),
        stat(False, area="medium", max_det=m2),
        stat(False, area="large", max_det=m2),
    ])  # fmt: skip
