"""COCO ground truth and results for the evaluator: the shared COCO layer (`pointglip_data.coco`) under the names
this stage has always exported.

`load_ground_truth` accepts a path, a COCO dict (extra fields such as `sample_token` or `box3d` are ignored) or a
pycocotools `COCO` object; `load_detections` accepts a path, the standard results list, a dict of columns, or
pycocotools' (N, 7) numpy layout. Every malformed entry raises CocoFormatError naming the source, the list index and
the field, with the same rules and messages as every other stage; `skip_invalid=True` drops bad result entries
instead and records how many were dropped. The array code downstream trusts these records.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from pointglip_data.coco import CocoDataset, CocoResults, load_dataset, load_results
from pointglip_data.errors import PointglipWarning

CocoGroundTruth = CocoDataset
CocoDetections = CocoResults


def load_ground_truth(source: Any) -> CocoGroundTruth:
    """Read and validate COCO ground truth from a path, a COCO dict, a pycocotools COCO object or a CocoGroundTruth.

    Warns when annotation id 0 occurs (pycocotools then counts a match to it as a false positive) and when there
    is no annotation at all (every AP is then undefined).
    """
    fresh = not isinstance(source, CocoDataset)
    truth = load_dataset(source, what="COCO ground-truth file")
    if fresh and (truth.ann_ids == 0).any():
        i = int(np.flatnonzero(truth.ann_ids == 0)[0])
        warnings.warn(
            f"{truth.source}: annotations[{i}].id is 0; pycocotools stores matches by annotation id with 0 meaning "
            "'unmatched', so a detection matched to it counts as a false positive (matched here too, for identical "
            "numbers; renumber ids from 1 to avoid it)",
            PointglipWarning,
            stacklevel=2,
        )
    if fresh and truth.num_annotations == 0:
        warnings.warn(
            f"{truth.source}: the ground truth has no annotations, so every AP and AR is undefined ('-')",
            PointglipWarning,
            stacklevel=2,
        )
    return truth


def load_detections(
    source: Any, gt: CocoGroundTruth, *, skip_invalid: bool = False, allow_empty: bool = False
) -> CocoDetections:
    """Read and validate COCO results against `gt` (see `pointglip_data.coco.load_results`)."""
    return load_results(source, gt, skip_invalid=skip_invalid, allow_empty=allow_empty)
