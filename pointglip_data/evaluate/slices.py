"""`evaluate --slice-by FIELD[,FIELD...]`: the 12 statistics on each subset of images sharing a value of an image
field (convert's `camera`, `scene_name`, or any key of the ground truth's `images[]`).

An image slice restricts both the ground truth and the detections to its images: exactly pycocotools with
`params.imgIds` set to those images. COCO matching is per image, so the evaluator's match states are reused as they
are; only the accumulation is redone on the slice's detections and counted ground truth (no IoU is recomputed).
Annotation fields (distance, visibility, lidar points) are not sliced here.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pointglip_data.errors import CocoFormatError, UsageError
from pointglip_data.evaluate.summary import STAT_NAMES
from pointglip_data.io.jsonio import read_json

MISSING = "(missing)"  # the value of an image without the field


@dataclass(frozen=True)
class SliceResult:
    """One slice: the field, its value (as text), its images, boxes and detections (evaluated categories), and the
    12 statistics (STAT_NAMES order, -1 where undefined)."""

    field: str
    value: str
    num_images: int
    num_ground_truth: int
    num_detections: int
    stats: tuple[float, ...]

    def to_dict(self) -> dict[str, Any]:
        return {
            "field": self.field,
            "value": self.value,
            "num_images": self.num_images,
            "num_ground_truth": self.num_ground_truth,
            "num_detections": self.num_detections,
            "summary": dict(zip(STAT_NAMES, self.stats)),
        }


def image_field_values(gt: Any, image_ids: np.ndarray, fields: Sequence[str]) -> dict[str, np.ndarray]:
    """Per field, (I,) object array of each image's value as text (image_ids order; MISSING where absent).

    gt: the ground truth as given to evaluate (a path or a COCO dict; its `images` list is read again). An unknown
    field (on no image) raises UsageError listing the fields the images have."""
    if isinstance(gt, (str, os.PathLike)):
        data = read_json(Path(gt), error=CocoFormatError, what="COCO ground-truth file")
    elif isinstance(gt, dict):
        data = gt
    else:
        raise UsageError("--slice-by needs the ground truth as a file or a COCO dict (its images' fields)")
    images = data.get("images") or []
    keys = sorted({k for img in images if isinstance(img, dict) for k in img} - {"id"})
    unknown = [f for f in fields if f not in keys]
    if unknown:
        raise UsageError(
            f"--slice-by: unknown image field {unknown[0]!r}; the images have: {', '.join(keys) or 'no fields'}"
        )
    pos = {int(img["id"]): i for i, img in enumerate(images)}
    order = [pos[int(i)] for i in image_ids]
    out = {}
    for f in fields:
        vals = np.empty(len(order), dtype=object)
        for j, i in enumerate(order):
            v = images[i].get(f, MISSING)
            vals[j] = v if isinstance(v, str) else MISSING if v is None else str(v)
        out[f] = vals
    return out


def parse_fields(text: str) -> tuple[str, ...]:
    """`"camera,scene_name"` -> the field names (UsageError when empty)."""
    fields = tuple(dict.fromkeys(f.strip() for f in text.split(",") if f.strip()))
    if not fields:
        raise UsageError("--slice-by: no field given (e.g. --slice-by camera)")
    return fields
