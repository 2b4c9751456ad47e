"""The source COCO file: read, validated at the boundary, and indexed as compact arrays for the samplers.

The original image, annotation and category records are kept verbatim so splits carry every extra field over.
Array order: images ascending by id, annotations ascending by id, categories as listed in the file.
"""

from __future__ import annotations

import hashlib
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pointglip_data.errors import CocoFormatError
from pointglip_data.io.gc import gc_paused
from pointglip_data.io.jsonio import dumps_json, parse_json, read_bytes


@dataclass(frozen=True, eq=False)
class CocoSource:
    """A validated COCO detection file. `name`: the file name recorded in outputs; `where`: the path as given, for
    error messages.

    image_ids: (N,) int64 ascending; image_records: the N image dicts in that order.
    cat_ids: (C,) int64 as listed; cat_names: C names; cat_records: the C category dicts.
    ann_ids: (M,) int64 ascending; ann_records: the M annotation dicts in that order;
    ann_image: (M,) int64 index into image_ids; ann_cat: (M,) int64 index into cat_ids; ann_crowd: (M,) bool.
    """

    name: str
    where: str
    sha256: str
    dataset: Mapping[str, Any]
    image_ids: np.ndarray
    image_records: tuple[dict, ...]
    cat_ids: np.ndarray
    cat_names: tuple[str, ...]
    cat_records: tuple[dict, ...]
    ann_ids: np.ndarray
    ann_records: tuple[dict, ...]
    ann_image: np.ndarray
    ann_cat: np.ndarray
    ann_crowd: np.ndarray

    @property
    def num_images(self) -> int:
        return len(self.image_records)

    @property
    def num_classes(self) -> int:
        return len(self.cat_records)

    def image_field(self, field: str) -> list[Any]:
        """The value of `field` for every image (id order); a missing field raises CocoFormatError."""
        values = [rec.get(field, _MISSING) for rec in self.image_records]
        for i, v in enumerate(values):
            if v is _MISSING or not isinstance(v, (str, int)) or isinstance(v, bool):
                what = "no field" if v is _MISSING else f"a non-string, non-integer value {v!r} in field"
                raise CocoFormatError(f"{self.where}: image id {int(self.image_ids[i])} has {what} '{field}'")
        return values


_MISSING = object()


def load_coco(
    source: str | os.PathLike[str] | Mapping[str, Any] | CocoSource, *, name: str | None = None
) -> CocoSource:
    """Read and validate a COCO detection file (a path, an already parsed dict, or a CocoSource, returned as is).

    Raises CocoFormatError naming the file, the record and the field for anything that is not COCO.
    """
    if isinstance(source, CocoSource):
        return source
    with gc_paused():
        return _load(source, name)


def _load(source: str | os.PathLike[str] | Mapping[str, Any], name: str | None) -> CocoSource:
    if isinstance(source, Mapping):
        label = name or "<memory>"
        digest = hashlib.sha256(dumps_json(dict(source), indent=False)).hexdigest()
        return _index(source, label, label, digest)
    path = Path(source)
    raw = read_bytes(path, error=CocoFormatError, what="COCO file")
    data = parse_json(raw, path, error=CocoFormatError)
    return _index(data, str(path), name or path.name, hashlib.sha256(raw).hexdigest())


def _index(data: Any, where: str, label: str, sha256: str) -> CocoSource:
    """Validate and index; errors name the file as given (`where`), the record keeps only its name (`label`)."""
    name = where
    if not isinstance(data, Mapping):
        raise CocoFormatError(f"{name}: not a COCO file (top level is {type(data).__name__}, expected an object)")
    for key in ("images", "annotations", "categories"):
        if key not in data:
            raise CocoFormatError(f"{name}: not a COCO file (no '{key}' list)")
        if not isinstance(data[key], list):
            raise CocoFormatError(f"{name}: '{key}' must be a list, got {type(data[key]).__name__}")
    images, anns, cats = data["images"], data["annotations"], data["categories"]
    _require_objects(images, "images", name)
    _require_objects(anns, "annotations", name)
    _require_objects(cats, "categories", name)

    image_ids_raw = _int_field(images, "images", "id", name)
    _require_unique(image_ids_raw, "images", "id", name)
    image_order = np.argsort(image_ids_raw, kind="stable")
    image_ids = image_ids_raw[image_order]

    cat_ids = _int_field(cats, "categories", "id", name)
    _require_unique(cat_ids, "categories", "id", name)
    cat_names = []
    for i, cat in enumerate(cats):
        nm = cat.get("name")
        if not isinstance(nm, str) or not nm.strip():
            raise CocoFormatError(f"{name}: categories[{i}].name: expected a non-empty string, got {nm!r}")
        cat_names.append(nm)
    dup = _first_duplicate(cat_names)
    if dup is not None:
        raise CocoFormatError(f"{name}: categories: name '{dup}' is used by two categories")

    ann_ids_raw = _int_field(anns, "annotations", "id", name)
    _require_unique(ann_ids_raw, "annotations", "id", name)
    ann_image_ids = _int_field(anns, "annotations", "image_id", name)
    ann_cat_ids = _int_field(anns, "annotations", "category_id", name)
    ann_image = _lookup(image_ids, ann_image_ids, "image_id", "images", name)
    cat_sort = np.argsort(cat_ids, kind="stable")
    ann_cat = cat_sort[_lookup(cat_ids[cat_sort], ann_cat_ids, "category_id", "categories", name)]
    _check_bboxes(anns, name)
    ann_crowd = _crowd_flags(anns, name)

    ann_order = np.argsort(ann_ids_raw, kind="stable")
    return CocoSource(
        name=label,
        where=where,
        sha256=sha256,
        dataset=data,
        image_ids=image_ids,
        image_records=tuple(images[i] for i in image_order),
        cat_ids=cat_ids,
        cat_names=tuple(cat_names),
        cat_records=tuple(cats),
        ann_ids=ann_ids_raw[ann_order],
        ann_records=tuple(anns[i] for i in ann_order),
        ann_image=ann_image[ann_order],
        ann_cat=ann_cat[ann_order].astype(np.int64),
        ann_crowd=ann_crowd[ann_order],
    )


def _require_objects(records: list, key: str, name: str) -> None:
    for i, rec in enumerate(records):
        if not isinstance(rec, dict):
            raise CocoFormatError(f"{name}: {key}[{i}]: expected an object, got {type(rec).__name__}")


def _int_field(records: Sequence[dict], key: str, field: str, name: str) -> np.ndarray:
    """The integer `field` of every record as (n,) int64; a missing or non-integer value names its index."""
    values = [rec.get(field) for rec in records]
    try:
        # One C-level pass: a list of plain ints becomes an integer array; None, floats and strings do not.
        arr = np.array(values)
        if arr.dtype.kind == "i" and arr.shape == (len(values),):
            return arr.astype(np.int64, copy=False)
    except (OverflowError, ValueError):
        pass
    if not values:
        return np.zeros(0, dtype=np.int64)
    for i, v in enumerate(values):
        if type(v) is not int:
            got = "nothing" if v is None else repr(v)
            raise CocoFormatError(f"{name}: {key}[{i}].{field}: expected an integer, got {got}")
        if not -(2**63) <= v < 2**63:
            raise CocoFormatError(f"{name}: {key}[{i}].{field}: integer {v} does not fit in 64 bits")
    raise AssertionError("unreachable")  # pragma: no cover


def _require_unique(values: np.ndarray, key: str, field: str, name: str) -> None:
    if len(values) < 2:
        return
    order = np.argsort(values, kind="stable")
    same = np.flatnonzero(values[order][1:] == values[order][:-1])
    if len(same):
        i, j = sorted((int(order[same[0]]), int(order[same[0] + 1])))
        raise CocoFormatError(f"{name}: {key}[{j}].{field}: {int(values[j])} repeats {key}[{i}].{field}")


def _first_duplicate(items: Sequence[str]) -> str | None:
    seen: set[str] = set()
    for item in items:
        if item in seen:
            return item
        seen.add(item)
    return None


def _lookup(sorted_ids: np.ndarray, wanted: np.ndarray, field: str, table: str, name: str) -> np.ndarray:
    """Index of each wanted id in `sorted_ids`; an id that is not there names the first annotation holding it."""
    pos = np.searchsorted(sorted_ids, wanted)
    pos_clipped = np.minimum(pos, max(len(sorted_ids) - 1, 0))
    ok = (
        (pos < len(sorted_ids)) & (sorted_ids[pos_clipped] == wanted)
        if len(sorted_ids)
        else np.zeros(len(wanted), bool)
    )
    if not np.all(ok):
        i = int(np.flatnonzero(~ok)[0])
        raise CocoFormatError(f"{name}: annotations[{i}].{field}: {int(wanted[i])} is not in '{table}'")
    return pos.astype(np.int64)


def _check_bboxes(anns: Sequence[dict], name: str) -> None:
    boxes = [a.get("bbox") for a in anns]
    try:
        arr = np.array(boxes)
        good = arr.dtype.kind in "iuf" and arr.shape == (len(boxes), 4)
    except (ValueError, TypeError, OverflowError):
        good = False
    if not boxes:
        return
    if good:
        arr = arr.astype(np.float64, copy=False)
        bad = ~np.isfinite(arr).all(axis=1) | (arr[:, 2] < 0) | (arr[:, 3] < 0)
        if not bad.any():
            return
        i = int(np.flatnonzero(bad)[0])
        raise CocoFormatError(
            f"{name}: annotations[{i}].bbox: {boxes[i]} must be 4 finite numbers [x, y, w, h] with w, h >= 0"
        )
    for i, b in enumerate(boxes):
        if not isinstance(b, list) or len(b) != 4:
            got = "nothing" if b is None else repr(b)
            raise CocoFormatError(f"{name}: annotations[{i}].bbox: expected [x, y, w, h], got {got}")
        for v in b:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise CocoFormatError(f"{name}: annotations[{i}].bbox: {b} holds a value that is not a finite number")
        if b[2] < 0 or b[3] < 0:
            raise CocoFormatError(f"{name}: annotations[{i}].bbox: {b} has a negative width or height")
    raise AssertionError("unreachable")  # pragma: no cover


def _crowd_flags(anns: Sequence[dict], name: str) -> np.ndarray:
    flags = [a.get("iscrowd", 0) for a in anns]
    try:
        arr = np.array(flags)
        if arr.dtype.kind in "ib" and arr.shape == (len(flags),) and ((arr == 0) | (arr == 1)).all():
            return arr.astype(bool)
    except (ValueError, TypeError, OverflowError):
        pass
    for i, f in enumerate(flags):
        if f not in (0, 1) or isinstance(f, float):
            raise CocoFormatError(f"{name}: annotations[{i}].iscrowd: expected 0 or 1, got {f!r}")
    return np.asarray(flags, dtype=bool).reshape(len(flags))


def group_images(src: CocoSource, field: str | None) -> tuple[np.ndarray, list[Any]]:
    """Sampling units: `(unit_of_image (N,) int64, unit_keys)`; without `field` every image is its own unit (keyed
    by id), with it the images sharing a value of `field` form one unit. Units are ordered by key (sorted first,
    so a seed's draw does not depend on the file's record order)."""
    if field is None:
        return np.arange(src.num_images, dtype=np.int64), [int(i) for i in src.image_ids]
    values = src.image_field(field)
    # Keys of mixed types sort by (type name, value) so ints and strings never compare directly.
    keys = sorted(set(values), key=lambda v: (type(v).__name__, v))
    index = {k: u for u, k in enumerate(keys)}
    return np.fromiter((index[v] for v in values), dtype=np.int64, count=len(values)), keys


def box_counts(src: CocoSource, unit_of_image: np.ndarray, num_units: int) -> np.ndarray:
    """Non-crowd boxes per (unit, class): (U, C) int64. Crowd boxes never count as shots."""
    keep = ~src.ann_crowd
    flat = unit_of_image[src.ann_image[keep]] * src.num_classes + src.ann_cat[keep]
    return np.bincount(flat, minlength=num_units * src.num_classes).reshape(num_units, src.num_classes)
