"""COCO ground truth and COCO results, validated once at the boundary and held as flat arrays.

`load_ground_truth` accepts a path, a COCO dict (extra fields such as `sample_token` or `box3d` are ignored) or a
pycocotools `COCO` object; `load_detections` accepts a path, the standard results list (`image_id`, `category_id`,
`bbox` [x, y, w, h], `score`), a dict of columns, or pycocotools' (N, 7) numpy layout. Every malformed entry raises
CocoFormatError naming the source, the list index and the field; `skip_invalid=True` drops bad result entries instead
and records how many were dropped. The array code downstream trusts these records.
"""

from __future__ import annotations

import json
import os
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from pointglip_data.errors import CocoFormatError, PointglipWarning
from pointglip_data.evaluate.fields import (
    FieldProblem,
    box_column,
    box_problem,
    first_problem_index,
    kind,
    number_column,
    number_problem,
    pluck,
)
from pointglip_data.io.gc import gc_paused
from pointglip_data.io.jsonio import read_json

_RESULT_FIELDS = ("image_id", "category_id", "bbox", "score")
_MAX_REASONS = 5


@dataclass(frozen=True, eq=False)
class CocoGroundTruth:
    """A COCO ground-truth file as arrays; annotations keep file order (pycocotools' tie-breaks depend on it).

    image_ids: (I,) int64, sorted and unique (pycocotools evaluates images in this order).
    category_ids: (K,) int64, sorted and unique; category_names: K names aligned with them.
    ann_ids: (G,) int64; ann_image_index / ann_category_index: (G,) int64 indices into image_ids / category_ids.
    boxes_xywh: (G, 4) float64, pixels, [x, y, w, h]; areas: (G,) float64, the `area` field (used for area ranges);
    iscrowd: (G,) bool.
    """

    source: str
    image_ids: np.ndarray
    category_ids: np.ndarray
    category_names: tuple[str, ...]
    ann_ids: np.ndarray
    ann_image_index: np.ndarray
    ann_category_index: np.ndarray
    boxes_xywh: np.ndarray
    areas: np.ndarray
    iscrowd: np.ndarray

    @property
    def num_images(self) -> int:
        return int(self.image_ids.size)

    @property
    def num_annotations(self) -> int:
        return int(self.ann_ids.size)

    def category_index(self, category_ids: np.ndarray) -> np.ndarray:
        """(N,) int64 indices into `self.category_ids`, or -1 where an id is not a ground-truth category."""
        return _lookup(self.category_ids, category_ids)

    def image_index(self, image_ids: np.ndarray) -> np.ndarray:
        """(N,) int64 indices into `self.image_ids`, or -1 where an id is not a ground-truth image."""
        return _lookup(self.image_ids, image_ids)


@dataclass(frozen=True, eq=False)
class CocoDetections:
    """COCO results as arrays in input order (pycocotools breaks score ties by it).

    image_index / category_index: (N,) int64 indices into the ground truth's image_ids / category_ids;
    boxes_xywh: (N, 4) float64, pixels, [x, y, w, h]; scores: (N,) float64; num_skipped: entries dropped by
    `skip_invalid`; skipped_reasons: the first few of those, each "index.field: problem".
    """

    source: str
    image_index: np.ndarray
    category_index: np.ndarray
    boxes_xywh: np.ndarray
    scores: np.ndarray
    num_skipped: int = 0
    skipped_reasons: tuple[str, ...] = field(default=())

    @property
    def num_detections(self) -> int:
        return int(self.scores.size)


def load_ground_truth(source: Any) -> CocoGroundTruth:
    """Read and validate COCO ground truth from a path, a COCO dict, a pycocotools COCO object or a CocoGroundTruth."""
    if isinstance(source, CocoGroundTruth):
        return source
    with gc_paused():
        return _load_ground_truth(source)


def _load_ground_truth(source: Any) -> CocoGroundTruth:
    name = "ground truth"
    if isinstance(source, (str, os.PathLike)):
        name = str(source)
        source = _read_json(source, "COCO ground-truth file")
    elif not isinstance(source, Mapping) and isinstance(getattr(source, "dataset", None), Mapping):
        source = source.dataset  # a pycocotools / faster-coco-eval COCO object
    if not isinstance(source, Mapping):
        raise CocoFormatError(
            f"{name}: expected a COCO object with images, annotations and categories, got {type(source).__name__}"
        )
    for key in ("images", "annotations", "categories"):
        if key not in source:
            raise CocoFormatError(f"{name}: not a COCO ground-truth file (no '{key}' list)")
        if not isinstance(source[key], list):
            raise CocoFormatError(f"{name}: '{key}' is {type(source[key]).__name__}, expected a list")

    def where(problem: FieldProblem, table: str) -> CocoFormatError:
        return CocoFormatError(f"{name}: {table}{problem}")

    images, anns, cats = source["images"], source["annotations"], source["categories"]
    try:
        raw_image_ids = number_column(pluck(images, "id"), "id", integer=True)
    except FieldProblem as p:
        raise where(p, "images") from None
    try:
        raw_cat_ids = number_column(pluck(cats, "id"), "id", integer=True)
        names = pluck(cats, "name", required=False)
    except FieldProblem as p:
        raise where(p, "categories") from None
    image_ids = _unique_ids(raw_image_ids, name, "images")
    cat_order = np.argsort(raw_cat_ids, kind="stable")
    category_ids = _unique_ids(raw_cat_ids, name, "categories")
    category_names = tuple(
        str(names[i]) if isinstance(names[i], str) and names[i] else f"category {raw_cat_ids[i]}" for i in cat_order
    )

    try:
        ann_ids = number_column(pluck(anns, "id"), "id", integer=True)
        ann_image_ids = number_column(pluck(anns, "image_id"), "image_id", integer=True)
        ann_cat_ids = number_column(pluck(anns, "category_id"), "category_id", integer=True)
        boxes = box_column(pluck(anns, "bbox"), "bbox")
        areas = number_column(pluck(anns, "area"), "area", integer=False)
        crowd_raw = pluck(anns, "iscrowd", required=False, default=0)
        iscrowd = number_column(crowd_raw, "iscrowd", integer=True)
    except FieldProblem as p:
        raise where(p, "annotations") from None
    image_index = _lookup(image_ids, ann_image_ids)
    category_index = _lookup(category_ids, ann_cat_ids)
    bad_image, bad_cat = image_index < 0, category_index < 0
    bad_area, bad_crowd = areas < 0, (iscrowd != 0) & (iscrowd != 1)
    if bad_image.any() or bad_cat.any() or bad_area.any() or bad_crowd.any():
        i = first_problem_index(bad_image, bad_cat, bad_area, bad_crowd)
        if bad_image[i]:
            problem = f"image_id: {ann_image_ids[i]} is not the id of any entry in 'images'"
        elif bad_cat[i]:
            problem = f"category_id: {ann_cat_ids[i]} is not the id of any entry in 'categories'"
        elif bad_area[i]:
            problem = f"area: {areas[i]!r} is negative"
        else:
            problem = f"iscrowd: {iscrowd[i]} is not 0 or 1"
        raise CocoFormatError(f"{name}: annotations[{i}].{problem}")
    # pycocotools indexes annotations by id: a repeated id silently replaces the earlier annotation everywhere.
    _unique_ids(ann_ids, name, "annotations")
    if (ann_ids == 0).any():
        i = int(np.flatnonzero(ann_ids == 0)[0])
        warnings.warn(
            f"{name}: annotations[{i}].id is 0; pycocotools stores matches by annotation id with 0 meaning "
            "'unmatched', so a detection matched to it counts as a false positive (matched here too, for identical "
            "numbers; renumber ids from 1 to avoid it)",
            PointglipWarning,
            stacklevel=2,
        )
    return CocoGroundTruth(
        source=name,
        image_ids=image_ids,
        category_ids=category_ids,
        category_names=category_names,
        ann_ids=ann_ids,
        ann_image_index=image_index,
        ann_category_index=category_index,
        boxes_xywh=boxes,
        areas=areas,
        iscrowd=iscrowd.astype(bool),
    )


def load_detections(
    source: Any, gt: CocoGroundTruth, *, skip_invalid: bool = False, allow_empty: bool = False
) -> CocoDetections:
    """Read and validate COCO results against `gt`; see the module docstring for the accepted forms.

    A result naming an image or category that `gt` lacks, a NaN or infinite score or coordinate, a negative width or
    height, a missing field or an empty list raises CocoFormatError (index and field), unless `skip_invalid`
    drops such entries (an empty list, or nothing left, still raises unless `allow_empty`).
    """
    if isinstance(source, CocoDetections):
        return source
    with gc_paused():
        return _load_detections(source, gt, skip_invalid=skip_invalid, allow_empty=allow_empty)


def _load_detections(source: Any, gt: CocoGroundTruth, *, skip_invalid: bool, allow_empty: bool) -> CocoDetections:
    name = "results"
    if isinstance(source, (str, os.PathLike)):
        name = str(source)
        source = _read_json(source, "COCO results file")
        if not isinstance(source, list):
            hint = " (a COCO ground-truth file?)" if isinstance(source, dict) and "annotations" in source else ""
            raise CocoFormatError(
                f"{name}: expected a COCO results list of {{image_id, category_id, bbox, score}} "
                f"objects, got {kind(source)}{hint}"
            )
    if isinstance(source, np.ndarray):
        source = _columns_from_numpy(source, name)
    records: list[Any] | None = None
    columns: Mapping[str, Any] | None = None
    if isinstance(source, Mapping):
        columns = source
    elif isinstance(source, list):
        records = source
        try:
            columns = {f: pluck(records, f) for f in _RESULT_FIELDS}
        except FieldProblem:
            columns = None  # some entry lacks a field or is not an object: the scan below names it
    else:
        raise CocoFormatError(
            f"{name}: expected a COCO results list of {{image_id, category_id, bbox, score}} objects, "
            f"got {type(source).__name__}"
        )
    dets: CocoDetections | None = None
    if columns is not None:
        try:
            dets = _detections_from_columns(columns, gt, name, skip_invalid=skip_invalid)
        except FieldProblem as problem:
            if records is None:
                raise CocoFormatError(f"{name}{problem}") from None
    malformed: list[str] = []
    if dets is None:
        good, malformed = _split_malformed(records)
        if not skip_invalid:
            raise CocoFormatError(f"{name}{malformed[0]}")
        good_columns = {f: pluck([records[i] for i in good], f) for f in _RESULT_FIELDS}
        dets = _detections_from_columns(good_columns, gt, name, skip_invalid=True, positions=np.asarray(good))
    if malformed:
        dets = replace(
            dets,
            num_skipped=dets.num_skipped + len(malformed),
            skipped_reasons=tuple((malformed + list(dets.skipped_reasons))[:_MAX_REASONS]),
        )
    if dets.num_skipped:
        warnings.warn(
            f"{name}: dropped {dets.num_skipped} invalid result entries (first: {name}{dets.skipped_reasons[0]})",
            PointglipWarning,
            stacklevel=3,
        )
    if dets.num_detections == 0 and not allow_empty:
        if dets.num_skipped:
            raise CocoFormatError(f"{name}: no valid detections left after dropping {dets.num_skipped} invalid entries")
        raise CocoFormatError(f"{name}: the results are empty (no detections to evaluate)")
    return dets


def _detections_from_columns(
    columns: Mapping[str, Any],
    gt: CocoGroundTruth,
    name: str,
    *,
    skip_invalid: bool,
    positions: np.ndarray | None = None,
) -> CocoDetections:
    """CocoDetections from columns (lists or arrays); a malformed value raises FieldProblem.

    positions: (N,) int64, each row's index in the caller's original list (for messages), or None for 0..N-1.
    """
    for f in _RESULT_FIELDS:
        if f not in columns:
            raise CocoFormatError(f"{name}: no '{f}' column (need {', '.join(_RESULT_FIELDS)})")
    lists = {f: _as_sequence(columns[f]) for f in _RESULT_FIELDS}
    n = len(lists["score"])
    if any(len(v) != n for v in lists.values()):
        lengths = ", ".join(f"{f}={len(v)}" for f, v in lists.items())
        raise CocoFormatError(f"{name}: columns have different lengths ({lengths})")
    image_ids = number_column(lists["image_id"], "image_id", integer=True)
    cat_ids = number_column(lists["category_id"], "category_id", integer=True)
    scores = number_column(lists["score"], "score", integer=False)
    boxes = box_column(lists["bbox"], "bbox")
    image_index = gt.image_index(image_ids)
    category_index = gt.category_index(cat_ids)
    bad_image, bad_cat = image_index < 0, category_index < 0
    bad = bad_image | bad_cat
    reasons: list[str] = []
    if bad.any():
        for i in np.flatnonzero(bad)[:_MAX_REASONS]:
            at = i if positions is None else positions[i]
            if bad_image[i]:
                reasons.append(f"[{at}].image_id: {image_ids[i]} is not an image of the ground truth ({gt.source})")
            else:
                reasons.append(f"[{at}].category_id: {cat_ids[i]} is not a category of the ground truth ({gt.source})")
        if not skip_invalid:
            raise CocoFormatError(f"{name}{reasons[0]}")
        keep = ~bad
        image_index, category_index = image_index[keep], category_index[keep]
        boxes, scores = boxes[keep], scores[keep]
    return CocoDetections(
        source=name,
        image_index=image_index,
        category_index=category_index,
        boxes_xywh=boxes,
        scores=scores,
        num_skipped=int(bad.sum()),
        skipped_reasons=tuple(reasons),
    )


def _split_malformed(records: list[Any]) -> tuple[list[int], list[str]]:
    """Find entries with a missing or malformed field; returns (indices of good entries, "[i].field: problem" each)."""
    good, reasons = [], []
    for i, r in enumerate(records):
        problem = _record_problem(i, r)
        if problem is None:
            good.append(i)
        else:
            reasons.append(str(problem))
    return good, reasons


def _record_problem(index: int, record: Any) -> FieldProblem | None:
    if not isinstance(record, Mapping):
        return FieldProblem(index, None, f"the entry is {kind(record)}, not an object")
    for f in _RESULT_FIELDS:
        if f not in record:
            return FieldProblem(index, f, "missing")
        v = record[f]
        problem = box_problem(v) if f == "bbox" else number_problem(v, integer=f != "score")
        if problem is not None:
            return FieldProblem(index, f, problem)
    return None


def _read_json(path: str | os.PathLike[str], what: str) -> Any:
    """Parse a JSON file; also accepts the NaN / Infinity tokens Python's `json.dump` writes (and pycocotools'
    `json.load` reads), so that the entry holding one is named by validation instead of failing the whole file."""
    try:
        return read_json(path, error=CocoFormatError, what=what)
    except CocoFormatError as exc:
        try:
            return json.loads(Path(path).read_bytes())
        except (OSError, ValueError):
            raise exc from None


def _columns_from_numpy(array: np.ndarray, name: str) -> dict[str, Any]:
    """pycocotools' `loadNumpyAnnotations` layout: (N, 7) rows [image_id, x, y, w, h, score, category_id]."""
    if array.ndim != 2 or array.shape[1] != 7:
        raise CocoFormatError(
            f"{name}: a numpy results array must be (N, 7) [image_id, x, y, w, h, score, "
            f"category_id], got shape {array.shape}"
        )
    return {"image_id": array[:, 0], "category_id": array[:, 6], "bbox": array[:, 1:5], "score": array[:, 5]}


def _as_sequence(column: Any) -> list[Any] | np.ndarray:
    return column if isinstance(column, (list, np.ndarray)) else list(column)


def _unique_ids(ids: np.ndarray, name: str, table: str) -> np.ndarray:
    """Sorted unique ids; a repeated id is an error naming both entries."""
    order = np.argsort(ids, kind="stable")
    sorted_ids = ids[order]
    dup = np.flatnonzero(sorted_ids[1:] == sorted_ids[:-1])
    if dup.size:
        first, second = sorted((int(order[dup[0]]), int(order[dup[0] + 1])))
        raise CocoFormatError(f"{name}: {table}[{second}].id: duplicate id {ids[second]} (also {table}[{first}])")
    return sorted_ids


def _lookup(sorted_ids: np.ndarray, ids: np.ndarray) -> np.ndarray:
    if sorted_ids.size == 0:
        return np.full(ids.shape, -1, dtype=np.int64)
    pos = np.searchsorted(sorted_ids, ids)
    pos_clipped = np.minimum(pos, sorted_ids.size - 1)
    return np.where(sorted_ids[pos_clipped] == ids, pos_clipped, -1).astype(np.int64)
