"""COCO results (detections), validated against the ground truth they claim to score, held as columns.

`load_results` accepts a path, the standard results list (`image_id`, `category_id`, `bbox` [x, y, w, h],
`score`), a dict of columns, or pycocotools' (N, 7) numpy layout. A result naming an image or category the ground
truth lacks, a boolean, null, string or fractional id, a NaN or infinite score or coordinate, a negative width or
height, a missing field or an empty list raises CocoFormatError "<file>[index].field: problem"; `skip_invalid=True`
drops bad entries instead and records how many (an empty list, or nothing left, still raises unless `allow_empty`).
"""

from __future__ import annotations

import itertools
import os
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from operator import attrgetter
from typing import Any

import msgspec
import numpy as np

from pointglip_data.coco.dataset import CocoDataset, parse_coco_json
from pointglip_data.coco.fields import (
    FieldProblem,
    box_column,
    box_problem,
    float_column,
    int_column,
    kind,
    number_problem,
    pluck,
)
from pointglip_data.errors import CocoFormatError, PointglipWarning
from pointglip_data.io.gc import gc_paused
from pointglip_data.io.jsonio import read_bytes

RESULT_FIELDS = ("image_id", "category_id", "bbox", "score")
_MAX_REASONS = 5


@dataclass(frozen=True, eq=False)
class CocoResults:
    """COCO results as arrays in input order (pycocotools breaks score ties by it).

    image_index / category_index: (N,) int64 indices into the ground truth's image_ids / category_ids;
    boxes_xywh: (N, 4) float64, pixels, [x, y, w, h]; scores: (N,) float64; num_skipped: entries dropped by
    `skip_invalid`; skipped_reasons: the first few of those, each "[index].field: problem".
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


def load_results(source: Any, gt: CocoDataset, *, skip_invalid: bool = False, allow_empty: bool = False) -> CocoResults:
    """Read and validate COCO results against `gt`; see the module docstring for the accepted forms."""
    if isinstance(source, CocoResults):
        return source
    with gc_paused():
        return _load(source, gt, skip_invalid=skip_invalid, allow_empty=allow_empty)


def _load(source: Any, gt: CocoDataset, *, skip_invalid: bool, allow_empty: bool) -> CocoResults:
    name = "results"
    if isinstance(source, (str, os.PathLike)):
        name = str(source)
        raw = read_bytes(source, error=CocoFormatError, what="COCO results file")
        fast = _typed_results(raw, gt, name)
        if fast is not None:
            return fast
        source = parse_coco_json(raw, name)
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
            columns = {f: pluck(records, f) for f in RESULT_FIELDS}
        except (FieldProblem, TypeError, AttributeError):
            columns = None  # some entry lacks a field or is not an object: the scan below names it
    else:
        raise CocoFormatError(
            f"{name}: expected a COCO results list of {{image_id, category_id, bbox, score}} objects, "
            f"got {type(source).__name__}"
        )
    dets: CocoResults | None = None
    if columns is not None:
        try:
            dets = _from_columns(columns, gt, name, skip_invalid=skip_invalid)
        except FieldProblem as problem:
            if records is None:
                raise CocoFormatError(f"{name}{problem}") from None
    malformed: list[str] = []
    if dets is None:
        assert records is not None  # columns from a mapping raise above; only a list of records gets here
        good, malformed = _split_malformed(records)
        if not skip_invalid:
            raise CocoFormatError(f"{name}{malformed[0]}")
        good_columns = {f: pluck([records[i] for i in good], f) for f in RESULT_FIELDS}
        dets = _from_columns(good_columns, gt, name, skip_invalid=True, positions=np.asarray(good, dtype=np.int64))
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
            stacklevel=4,
        )
    if dets.num_detections == 0 and not allow_empty:
        if dets.num_skipped:
            raise CocoFormatError(f"{name}: no valid detections left after dropping {dets.num_skipped} invalid entries")
        raise CocoFormatError(f"{name}: the results are empty (no detections to evaluate)")
    return dets


def _from_columns(
    columns: Mapping[str, Any],
    gt: CocoDataset,
    name: str,
    *,
    skip_invalid: bool,
    positions: np.ndarray | None = None,
) -> CocoResults:
    """CocoResults from columns (lists or arrays); a malformed value raises FieldProblem.

    positions: (N,) int64, each row's index in the caller's original list (for messages), or None for 0..N-1.
    """
    for f in RESULT_FIELDS:
        if f not in columns:
            raise CocoFormatError(f"{name}: no '{f}' column (need {', '.join(RESULT_FIELDS)})")
    lists = {f: _as_sequence(columns[f]) for f in RESULT_FIELDS}
    n = len(lists["score"])
    if any(len(v) != n for v in lists.values()):
        lengths = ", ".join(f"{f}={len(v)}" for f, v in lists.items())
        raise CocoFormatError(f"{name}: columns have different lengths ({lengths})")
    image_ids = int_column(lists["image_id"], "image_id")
    cat_ids = int_column(lists["category_id"], "category_id")
    scores = float_column(lists["score"], "score")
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
    return CocoResults(
        source=name,
        image_index=image_index,
        category_index=category_index,
        boxes_xywh=boxes,
        scores=scores,
        num_skipped=int(bad.sum()),
        skipped_reasons=tuple(reasons),
    )


class _Result(msgspec.Struct, gc=False):
    image_id: int
    category_id: int
    bbox: list[float]
    score: float


_TYPED = msgspec.json.Decoder(list[_Result])


def _typed_results(raw: bytes, gt: CocoDataset, name: str) -> CocoResults | None:
    """Results decoded straight into columns when every entry is valid; None otherwise (the caller then parses and
    scans the file, which names the problem or drops what `skip_invalid` allows)."""
    try:
        rows = _TYPED.decode(raw)
        n = len(rows)
        boxes_list = list(map(attrgetter("bbox"), rows))
        if n == 0 or set(map(len, boxes_list)) != {4}:
            return None
        image_ids = np.fromiter(map(attrgetter("image_id"), rows), np.int64, count=n)
        cat_ids = np.fromiter(map(attrgetter("category_id"), rows), np.int64, count=n)
        scores = np.fromiter(map(attrgetter("score"), rows), np.float64, count=n)
        boxes = np.fromiter(itertools.chain.from_iterable(boxes_list), np.float64, count=4 * n).reshape(n, 4)
    except (msgspec.DecodeError, OverflowError, ValueError):
        return None
    if not (np.isfinite(boxes).all() and np.isfinite(scores).all()) or (boxes[:, 2:] < 0).any():
        return None
    image_index, category_index = gt.image_index(image_ids), gt.category_index(cat_ids)
    if (image_index < 0).any() or (category_index < 0).any():
        return None
    return CocoResults(name, image_index, category_index, boxes, scores)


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


def result_problem(index: int, record: Any) -> FieldProblem | None:
    """What is wrong with one entry of a results list by the rules `load_results` applies ("[index].field:
    problem"), or None; for readers that check entries against something other than a ground truth (lift)."""
    return _record_problem(index, record)


def _record_problem(index: int, record: Any) -> FieldProblem | None:
    if not isinstance(record, Mapping):
        return FieldProblem(index, None, f"the entry is {kind(record)}, not an object")
    for f in RESULT_FIELDS:
        if f not in record:
            return FieldProblem(index, f, "missing")
        v = record[f]
        problem = box_problem(v) if f == "bbox" else number_problem(v, integer=f != "score")
        if problem is not None:
            return FieldProblem(index, f, problem)
    return None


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
