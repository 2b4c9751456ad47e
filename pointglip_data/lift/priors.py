"""Per-class size priors (width, length, height in metres), and the class names lift writes.

Sources, never the split being lifted: a training COCO's `box3d` fields (convert writes them), the dataroot's
annotations of training samples, or a JSON file `{"class name": [w, l, h], ...}` (`--size-priors`). A class with no
prior (an open-vocabulary name none of these know) gets no blending: its box is the extent its points span
(documented in docs/lift.md).
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pointglip_data.coco import load_dataset
from pointglip_data.convert.classes import RAW_PROMPT_NAMES
from pointglip_data.errors import CocoFormatError, UsageError
from pointglip_data.evaluate3d.config import CATEGORY_TO_DETECTION, DETECTION_NAMES
from pointglip_data.io.jsonio import read_json


def detection_name(category_name: str, nuscenes_name: str | None = None) -> str:
    """The name a class is written under: one of the 10 nuScenes detection names where the COCO category maps
    to one (its `nuscenes_name` is a detection name or a nuScenes category of one, or its name is a detection name
    with spaces), else the category's own name (an open-vocabulary class)."""
    for key in (nuscenes_name, category_name):
        if key is None:
            continue
        if key in DETECTION_NAMES:
            return key
        if key in CATEGORY_TO_DETECTION:
            return CATEGORY_TO_DETECTION[key]
        if key.replace(" ", "_") in DETECTION_NAMES:
            return key.replace(" ", "_")
    return category_name


@dataclass(frozen=True)
class SizePriors:
    """class name -> (width, length, height) metres; `source` says where they came from."""

    sizes: dict[str, tuple[float, float, float]]
    source: str
    counts: dict[str, int]  # boxes each prior was measured from (0 for a file's values)

    def lookup(self, names: Iterable[str]) -> tuple[np.ndarray, np.ndarray]:
        """Priors (D, 3) w, l, h and `known` (D,) bool for class names; unknown rows are NaN."""
        names = list(names)
        out = np.full((len(names), 3), np.nan)
        known = np.zeros(len(names), dtype=bool)
        for i, n in enumerate(names):
            s = self.sizes.get(n)
            if s is not None:
                out[i] = s
                known[i] = True
        return out, known

    def to_dict(self) -> dict:
        return {"source": self.source, "sizes": {k: list(v) for k, v in self.sizes.items()}, "counts": self.counts}


def priors_from_sizes(names: list[str], sizes_wlh: np.ndarray, source: str) -> SizePriors:
    """Median size per class of boxes (names (M,), sizes (M, 3) w, l, h)."""
    sizes = np.asarray(sizes_wlh, dtype=np.float64).reshape(-1, 3)
    out: dict[str, tuple[float, float, float]] = {}
    counts: dict[str, int] = {}
    arr = np.asarray(names, dtype=object)
    for name in sorted(set(names)):
        rows = sizes[arr == name]
        rows = rows[np.isfinite(rows).all(axis=1) & (rows > 0).all(axis=1)]
        if len(rows):
            out[name] = tuple(float(v) for v in np.median(rows, axis=0))
            counts[name] = len(rows)
    return SizePriors(out, source, counts)


def priors_from_coco(path: str | os.PathLike[str]) -> SizePriors:
    """Priors from a COCO file whose annotations carry convert's `box3d` (centre, size w l h, rotation)."""
    p = Path(path)
    coco = load_dataset(p, keep_records=True).raw  # the COCO layer's rules: every category has an id and a name
    cats = {c["id"]: detection_name(c["name"], c.get("nuscenes_name")) for c in coco.get("categories", [])}
    names, sizes = [], []
    for i, a in enumerate(coco["annotations"]):
        box3d = a.get("box3d")
        if box3d is None:
            continue
        if not isinstance(box3d, list) or len(box3d) != 10 or a.get("category_id") not in cats:
            raise CocoFormatError(f"{p}: annotations[{i}]: box3d must be 10 numbers and category_id a category")
        names.append(cats[a["category_id"]])
        sizes.append(box3d[3:6])
    if not names:
        raise UsageError(f"{p}: no annotation has a box3d field; give --size-priors")
    return priors_from_sizes(names, np.array(sizes, dtype=np.float64), f"{p} (box3d, {len(names)} boxes)")


def priors_from_annotations(category_names: list[str], sizes_wlh: np.ndarray, source: str) -> SizePriors:
    """Priors from nuScenes annotations: each box counts for its detection class and for its raw prompt name."""
    names, rows = [], []
    sizes = np.asarray(sizes_wlh, dtype=np.float64).reshape(-1, 3)
    for cat, size in zip(category_names, sizes):
        for n in {CATEGORY_TO_DETECTION.get(cat), RAW_PROMPT_NAMES.get(cat)} - {None}:
            names.append(n)
            rows.append(size)
    return priors_from_sizes(names, np.array(rows).reshape(-1, 3), source)


def load_priors_file(path: str | os.PathLike[str]) -> SizePriors:
    """`{"class name": [width, length, height], ...}` (metres, > 0); a COCO file with box3d fields also works."""
    p = Path(path)
    obj = read_json(p, error=UsageError, what="size priors file")
    if isinstance(obj, dict) and "annotations" in obj:
        return priors_from_coco(p)
    if not isinstance(obj, dict) or not obj:
        raise UsageError(f"{p}: size priors must be a JSON object of class name -> [width, length, height]")
    sizes: dict[str, tuple[float, float, float]] = {}
    for name, v in obj.items():
        ok = (
            isinstance(v, list)
            and len(v) == 3
            and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)
            and all(np.isfinite(x) and x > 0 for x in v)
        )
        if not ok:
            raise UsageError(f"{p}: '{name}': expected [width, length, height], three numbers > 0, found {v!r}")
        sizes[str(name)] = (float(v[0]), float(v[1]), float(v[2]))
    return SizePriors(sizes, str(p), dict.fromkeys(sizes, 0))
