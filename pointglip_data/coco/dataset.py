"""COCO ground truth (detection): read once, validated with the strictest rules any stage needs, held as columns.

Every stage reads ground truth through `load_dataset` (evaluate, fewshot, the detector's train / detect), so one file
is accepted or refused the same way everywhere, with the same one-line CocoFormatError naming the file, the entry
and the field, e.g. "coco_val.json: images[3].id: duplicate id 12 (also images[0])". The rules:

- the top level is an object with `images`, `annotations` and `categories` lists of objects;
- `images[i].id`, `categories[i].id`, `annotations[i].id`, `.image_id`, `.category_id`: JSON integers (never
  booleans, never `2.0`), ids unique per table, references resolved;
- `categories[i].name`: a non-empty string, unique;
- `annotations[i].bbox`: four finite numbers [x, y, w, h], w, h >= 0; `.area`: a finite number >= 0;
  `.iscrowd`: 0 or 1 (absent means 0);
- `images[i].width` / `.height` where present: positive integers; `.file_name` where present: a string.

Extra fields are allowed and kept verbatim in `raw` when `keep_records=True` (fewshot carries them into its splits).
"""

from __future__ import annotations

import hashlib
import itertools
import json
import os
from collections.abc import Mapping
from dataclasses import dataclass
from operator import attrgetter
from pathlib import Path
from typing import Any, Literal

import msgspec
import numpy as np
import orjson

from pointglip_data.coco.fields import (
    FieldProblem,
    box_column,
    first_problem_index,
    float_column,
    int_column,
    pluck,
    require_objects,
    short,
    string_column,
)
from pointglip_data.errors import CocoFormatError
from pointglip_data.io.gc import gc_paused
from pointglip_data.io.jsonio import dumps_json, read_bytes

TABLES = ("images", "annotations", "categories")


@dataclass(frozen=True, eq=False)
class CocoDataset:
    """A validated COCO detection file as arrays.

    source: the path as given (or "ground truth" for an in-memory dict), for messages; name: the file name.
    image_ids: (I,) int64 ascending and unique; image_file_index: (I,) int64, each image's position in `images`.
    category_ids: (K,) int64 ascending and unique; category_names: K names aligned with them;
    category_file_index: (K,) int64, each category's position in `categories`.
    ann_ids: (G,) int64 in file order (pycocotools' tie-breaks depend on it); ann_image_index / ann_category_index:
    (G,) int64 indices into image_ids / category_ids; boxes_xywh: (G, 4) float64 pixels [x, y, w, h];
    areas: (G,) float64, the `area` field; iscrowd: (G,) bool.
    raw: the parsed file (every record verbatim) and sha256: of its bytes, when loaded with `keep_records=True`;
    with `keep_records="lazy"`, `data` holds the file's bytes instead and `record_spans` parses records on demand.
    """

    source: str
    name: str
    image_ids: np.ndarray
    image_file_index: np.ndarray
    category_ids: np.ndarray
    category_names: tuple[str, ...]
    category_file_index: np.ndarray
    ann_ids: np.ndarray
    ann_image_index: np.ndarray
    ann_category_index: np.ndarray
    boxes_xywh: np.ndarray
    areas: np.ndarray
    iscrowd: np.ndarray
    raw: Mapping[str, Any] | None = None
    sha256: str | None = None
    data: bytes | None = None

    @property
    def num_images(self) -> int:
        return int(self.image_ids.size)

    @property
    def num_categories(self) -> int:
        return int(self.category_ids.size)

    @property
    def num_annotations(self) -> int:
        return int(self.ann_ids.size)

    def category_index(self, category_ids: np.ndarray) -> np.ndarray:
        """(N,) int64 indices into `self.category_ids`, or -1 where an id is not a category of this file."""
        return lookup(self.category_ids, category_ids)

    def image_index(self, image_ids: np.ndarray) -> np.ndarray:
        """(N,) int64 indices into `self.image_ids`, or -1 where an id is not an image of this file."""
        return lookup(self.image_ids, image_ids)

    def records(self, table: str) -> list[dict]:
        """The records of `table` as listed in the file (needs `keep_records=True`)."""
        if self.raw is None:
            raise ValueError(f"{self.source}: loaded without keep_records=True, the records were not kept")
        return self.raw[table]


def load_dataset(
    source: Any, *, keep_records: bool | Literal["lazy"] = False, name: str | None = None, what: str = "COCO file"
) -> CocoDataset:
    """Read and validate COCO ground truth from a path, a COCO dict, a pycocotools `COCO` object or a CocoDataset.

    keep_records: True keeps the parsed records (`raw`) and the file's sha256 (a dict's: of its compact JSON);
    "lazy" keeps the sha256 and, for a path, the bytes (`data`, records parsed on demand by `record_spans`).
    what: how a missing or unreadable path is named ("COCO ground-truth file not found").

    A file is first decoded straight into typed columns (msgspec, which refuses booleans, `2.0` and null where an
    integer or number belongs); only a file that fails that, or any later check, is parsed again into Python
    objects and scanned to name the first bad entry, so every message comes from one place.
    """
    if isinstance(source, CocoDataset):
        if keep_records and source.raw is None and source.data is None:
            raise ValueError(f"{source.source}: a CocoDataset without records; load it with keep_records=True")
        return source
    with gc_paused():
        return _load(source, keep_records, name, what)


def read_coco_json(path: str | os.PathLike[str], what: str) -> tuple[Any, bytes]:
    """(parsed JSON, raw bytes) of a COCO file. The NaN / Infinity tokens Python's `json.dump` writes (and
    pycocotools' `json.load` reads) are parsed too, so validation names the entry holding one."""
    raw = read_bytes(path, error=CocoFormatError, what=what)
    return parse_coco_json(raw, path), raw


def parse_coco_json(raw: bytes, where: str | os.PathLike[str]) -> Any:
    """Parse a COCO file's bytes (NaN / Infinity tokens too); malformed JSON raises CocoFormatError."""
    try:
        return orjson.loads(raw)
    except orjson.JSONDecodeError as exc:
        try:
            return json.loads(raw)
        except ValueError:
            raise CocoFormatError(f"{Path(where)}: malformed JSON ({exc})") from None


def _load(source: Any, keep_records: bool | Literal["lazy"], name: str | None, what: str) -> CocoDataset:
    where, digest = "ground truth", None
    if isinstance(source, (str, os.PathLike)):
        where = str(source)
        label = name or Path(where).name
        raw = read_bytes(source, error=CocoFormatError, what=what)
        if keep_records:
            digest = hashlib.sha256(raw).hexdigest()
        columns = _typed_columns(raw)
        if columns is not None:
            parsed = parse_coco_json(raw, where) if keep_records is True else None
            data = raw if keep_records == "lazy" else None
            return CocoDataset(source=where, name=label, **columns, raw=parsed, sha256=digest, data=data)
        source = parse_coco_json(raw, where)
    else:
        if not isinstance(source, Mapping) and isinstance(getattr(source, "dataset", None), Mapping):
            source = source.dataset  # a pycocotools / faster-coco-eval COCO object
        where = name or where
        label = where
        if keep_records and isinstance(source, Mapping):
            digest = hashlib.sha256(dumps_json(dict(source), indent=False)).hexdigest()
    if not isinstance(source, Mapping):
        raise CocoFormatError(
            f"{where}: expected a COCO object with images, annotations and categories, got {type(source).__name__}"
        )
    for key in TABLES:
        if key not in source:
            raise CocoFormatError(f"{where}: not a COCO ground-truth file (no '{key}' list)")
        if not isinstance(source[key], list):
            raise CocoFormatError(f"{where}: '{key}' is {type(source[key]).__name__}, expected a list")
    try:
        columns = _validate(source)
    except _TableProblem as exc:
        raise CocoFormatError(f"{where}: {exc.table}{exc.problem}") from None
    return CocoDataset(source=where, name=label, **columns, raw=source if keep_records else None, sha256=digest)


class _Image(msgspec.Struct, gc=False):
    id: int
    width: int | msgspec.UnsetType = msgspec.UNSET
    height: int | msgspec.UnsetType = msgspec.UNSET
    file_name: str | msgspec.UnsetType = msgspec.UNSET


class _Annotation(msgspec.Struct, gc=False):
    id: int
    image_id: int
    category_id: int
    bbox: list[float]
    area: float
    iscrowd: int = 0


class _Category(msgspec.Struct, gc=False):
    id: int
    name: str


class _File(msgspec.Struct, gc=False):
    images: list[_Image]
    annotations: list[_Annotation]
    categories: list[_Category]


_TYPED = msgspec.json.Decoder(_File)
_TOP_SPANS = msgspec.json.Decoder(dict[str, msgspec.Raw])
_LIST_SPANS = msgspec.json.Decoder(list[msgspec.Raw])


def _typed_columns(raw: bytes) -> dict[str, Any] | None:
    """The columns of a valid file decoded without building a dict per record; None when anything is off (the
    caller then parses and scans it, which names the problem)."""
    try:
        f = _TYPED.decode(raw)
        images, anns, cats = f.images, f.annotations, f.categories
        n = len(anns)
        widths = [v for v in map(attrgetter("width"), images) if v is not msgspec.UNSET]
        heights = [v for v in map(attrgetter("height"), images) if v is not msgspec.UNSET]
        if (widths and min(widths) <= 0) or (heights and min(heights) <= 0):
            return None
        boxes = list(map(attrgetter("bbox"), anns))
        if n and set(map(len, boxes)) != {4}:
            return None
        columns: dict[str, Any] = {
            "image_ids": np.fromiter(map(attrgetter("id"), images), np.int64, count=len(images)),
            "cat_ids": np.fromiter(map(attrgetter("id"), cats), np.int64, count=len(cats)),
            "cat_names": list(map(attrgetter("name"), cats)),
            "ann_ids": np.fromiter(map(attrgetter("id"), anns), np.int64, count=n),
            "ann_image_ids": np.fromiter(map(attrgetter("image_id"), anns), np.int64, count=n),
            "ann_cat_ids": np.fromiter(map(attrgetter("category_id"), anns), np.int64, count=n),
            "boxes": np.fromiter(itertools.chain.from_iterable(boxes), np.float64, count=4 * n).reshape(n, 4),
            "areas": np.fromiter(map(attrgetter("area"), anns), np.float64, count=n),
            "iscrowd": np.fromiter(map(attrgetter("iscrowd"), anns), np.int64, count=n),
        }
    except (msgspec.DecodeError, OverflowError, ValueError):
        return None
    if not all(columns["cat_names"]) or not all(map(str.strip, columns["cat_names"])):
        return None
    if not (np.isfinite(columns["boxes"]).all() and np.isfinite(columns["areas"]).all()):
        return None
    try:
        return _assemble(**columns)
    except _TableProblem:
        return None


def record_spans(data: bytes) -> tuple[dict[str, Any], dict[str, list[msgspec.Raw]]]:
    """(top-level values other than the three tables, parsed; {table: one raw JSON span per record}) of a file
    `load_dataset` accepted. A span parses with `orjson.loads(memoryview(span))`."""
    top = _TOP_SPANS.decode(data)
    tables = {t: _LIST_SPANS.decode(top.pop(t)) for t in TABLES}
    return {k: orjson.loads(memoryview(v)) for k, v in top.items()}, tables


class _TableProblem(Exception):
    def __init__(self, table: str, problem: FieldProblem | str) -> None:
        super().__init__(f"{table}{problem}")
        self.table, self.problem = table, problem


def _validate(data: Mapping[str, Any]) -> dict[str, Any]:
    images, anns, cats = data["images"], data["annotations"], data["categories"]
    with _in("images"):
        require_objects(images)
        raw_image_ids = int_column(pluck(images, "id"), "id", json_integer=True)
        for f in ("width", "height"):
            sizes = pluck(images, f, required=False, default=1)
            values = int_column(sizes, f, json_integer=True)
            if (values <= 0).any():
                i = int(np.flatnonzero(values <= 0)[0])
                raise FieldProblem(i, f, f"{short(sizes[i])} is not a positive number of pixels")
        names = pluck(images, "file_name", required=False, default="")
        string_column(names, "file_name", nonempty=False)
    _unique_ids(raw_image_ids, "images")
    with _in("categories"):
        require_objects(cats)
        raw_cat_ids = int_column(pluck(cats, "id"), "id", json_integer=True)
        cat_names = string_column(pluck(cats, "name"), "name")
    _unique_ids(raw_cat_ids, "categories")
    with _in("annotations"):
        require_objects(anns)
        ann_ids = int_column(pluck(anns, "id"), "id", json_integer=True)
        ann_image_ids = int_column(pluck(anns, "image_id"), "image_id", json_integer=True)
        ann_cat_ids = int_column(pluck(anns, "category_id"), "category_id", json_integer=True)
        boxes = box_column(pluck(anns, "bbox"), "bbox")
        areas = float_column(pluck(anns, "area"), "area")
        crowd_raw = pluck(anns, "iscrowd", required=False, default=0)
        iscrowd = int_column(crowd_raw, "iscrowd", json_integer=True)
    return _assemble(raw_image_ids, raw_cat_ids, cat_names, ann_ids, ann_image_ids, ann_cat_ids, boxes, areas, iscrowd)


def _assemble(
    image_ids: np.ndarray,
    cat_ids: np.ndarray,
    cat_names: list[str],
    ann_ids: np.ndarray,
    ann_image_ids: np.ndarray,
    ann_cat_ids: np.ndarray,
    boxes: np.ndarray,
    areas: np.ndarray,
    iscrowd: np.ndarray,
) -> dict[str, Any]:
    """The checks across fields and tables (unique ids and names, references, ranges) and the CocoDataset columns,
    from columns whose types are already checked (file order); the first problem raises _TableProblem."""
    image_file_index, image_ids = _unique_ids(image_ids, "images")
    category_file_index, category_ids = _unique_ids(cat_ids, "categories")
    seen: dict[str, int] = {}
    for i, nm in enumerate(cat_names):
        if nm in seen:
            raise _TableProblem("categories", FieldProblem(i, "name", f"{nm!r} is also categories[{seen[nm]}].name"))
        seen[nm] = i
    if (boxes[:, 2:] < 0).any():
        i = int(np.flatnonzero((boxes[:, 2:] < 0).any(axis=1))[0])
        w, h = (short(float(v)) for v in boxes[i, 2:])
        raise _TableProblem("annotations", FieldProblem(i, "bbox", f"negative width or height (w={w}, h={h})"))
    image_index = lookup(image_ids, ann_image_ids)
    category_index = lookup(category_ids, ann_cat_ids)
    bad_image, bad_cat = image_index < 0, category_index < 0
    bad_area, bad_crowd = areas < 0, (iscrowd != 0) & (iscrowd != 1)
    if bad_image.any() or bad_cat.any() or bad_area.any() or bad_crowd.any():
        i = first_problem_index(bad_image, bad_cat, bad_area, bad_crowd)
        if bad_image[i]:
            problem = f"image_id: {ann_image_ids[i]} is not the id of any entry in 'images'"
        elif bad_cat[i]:
            problem = f"category_id: {ann_cat_ids[i]} is not the id of any entry in 'categories'"
        elif bad_area[i]:
            problem = f"area: {float(areas[i])!r} is negative"
        else:
            problem = f"iscrowd: {iscrowd[i]} is not 0 or 1"
        raise _TableProblem("annotations", f"[{i}].{problem}")
    # pycocotools indexes annotations by id: a repeated id silently replaces the earlier annotation everywhere.
    _unique_ids(ann_ids, "annotations")
    return {
        "image_ids": image_ids,
        "image_file_index": image_file_index,
        "category_ids": category_ids,
        "category_names": tuple(cat_names[i] for i in category_file_index),
        "category_file_index": category_file_index,
        "ann_ids": ann_ids,
        "ann_image_index": image_index,
        "ann_category_index": category_index,
        "boxes_xywh": boxes,
        "areas": areas,
        "iscrowd": iscrowd.astype(bool),
    }


class _in:
    """Turn a FieldProblem raised inside into a _TableProblem naming `table`."""

    def __init__(self, table: str) -> None:
        self.table = table

    def __enter__(self) -> None:
        return None

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if isinstance(exc, FieldProblem):
            raise _TableProblem(self.table, exc) from None


def _unique_ids(ids: np.ndarray, table: str) -> tuple[np.ndarray, np.ndarray]:
    """(order, sorted ids): the stable argsort of `ids` and the ids it sorts; a repeated id names both entries."""
    order = np.argsort(ids, kind="stable")
    sorted_ids = ids[order]
    dup = np.flatnonzero(sorted_ids[1:] == sorted_ids[:-1])
    if dup.size:
        first, second = sorted((int(order[dup[0]]), int(order[dup[0] + 1])))
        raise _TableProblem(table, f"[{second}].id: duplicate id {ids[second]} (also {table}[{first}])")
    return order.astype(np.int64), sorted_ids


def lookup(sorted_ids: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """(N,) int64: the index of each of `ids` in `sorted_ids` (ascending, unique), or -1 where absent."""
    ids = np.asarray(ids)
    if sorted_ids.size == 0:
        return np.full(ids.shape, -1, dtype=np.int64)
    pos = np.searchsorted(sorted_ids, ids)
    pos_clipped = np.minimum(pos, sorted_ids.size - 1)
    return np.where(sorted_ids[pos_clipped] == ids, pos_clipped, -1).astype(np.int64)
