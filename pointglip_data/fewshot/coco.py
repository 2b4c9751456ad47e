"""The source COCO file: read and validated by the shared COCO layer (`pointglip_data.coco`), indexed as compact
arrays for the samplers.

The original image, annotation and category records are kept verbatim so splits carry every extra field over.
Array order: images ascending by id, annotations ascending by id, categories as listed in the file.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import orjson

from pointglip_data.coco import CocoDataset, load_dataset
from pointglip_data.coco.dataset import record_spans
from pointglip_data.errors import CocoFormatError
from pointglip_data.io.gc import gc_paused


@dataclass(frozen=True, eq=False)
class CocoSource:
    """A validated COCO detection file. `name`: the file name recorded in outputs; `where`: the path as given, for
    error messages.

    image_ids: (N,) int64 ascending; image_records: the N image dicts in that order.
    cat_ids: (C,) int64 as listed; cat_names: C names; cat_records: the C category dicts.
    ann_ids: (M,) int64 ascending; ann_records: the M annotation dicts in that order;
    ann_image: (M,) int64 index into image_ids; ann_cat: (M,) int64 index into cat_ids; ann_crowd: (M,) bool.
    Records read from a file are parsed when first used (a split reads only its own images' records).
    """

    name: str
    where: str
    sha256: str
    dataset: Mapping[str, Any]
    image_ids: np.ndarray
    image_records: Sequence[dict]
    cat_ids: np.ndarray
    cat_names: tuple[str, ...]
    cat_records: tuple[dict, ...]
    ann_ids: np.ndarray
    ann_records: Sequence[dict]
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


class LazyRecords(Sequence):
    """Records of a validated file, each parsed from its raw JSON span the first time it is read (then kept).

    spans: one raw span per record, file order; order: (N,) int64, the file position of item i (None: file order).
    """

    def __init__(self, spans: Sequence[Any], order: np.ndarray | None = None) -> None:
        self._spans = spans
        self._order = order
        self._parsed: list[dict | None] = [None] * len(spans)

    def __len__(self) -> int:
        return len(self._parsed)

    def __getitem__(self, i: Any) -> Any:
        if isinstance(i, slice):
            return [self[k] for k in range(*i.indices(len(self)))]
        k = int(i) if self._order is None else int(self._order[i])
        rec = self._parsed[k]
        if rec is None:
            rec = self._parsed[k] = orjson.loads(memoryview(self._spans[k]))
        return rec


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
        return _index(load_dataset(source, keep_records=True, name=label), label)
    data = load_dataset(source, keep_records="lazy")
    return _index(data, name or data.name)


def _index(data: CocoDataset, label: str) -> CocoSource:
    """The id-ordered view the samplers use, over the validated dataset (`where`: the path as given, for errors;
    `name`: the name recorded in outputs). Categories stay as listed in the file (class order of the draws)."""
    # category k of the file is data.category_ids[listed[k]]; annotation j's class is listed_of[ann_category_index]
    listed = np.argsort(data.category_file_index, kind="stable")
    ann_order = np.argsort(data.ann_ids, kind="stable")
    if data.raw is not None:
        raw = data.raw
        images, anns, cats = raw["images"], raw["annotations"], raw["categories"]
        image_records: Sequence[dict] = tuple(images[i] for i in data.image_file_index.tolist())
        ann_records: Sequence[dict] = tuple(anns[i] for i in ann_order.tolist())
    else:
        assert data.data is not None  # keep_records="lazy" keeps the bytes of a file the typed path accepted
        extras, spans = record_spans(data.data)
        cats = [orjson.loads(memoryview(c)) for c in spans["categories"]]
        image_records = LazyRecords(spans["images"], data.image_file_index)
        ann_records = LazyRecords(spans["annotations"], ann_order)
        raw = {**extras, "images": LazyRecords(spans["images"]), "annotations": LazyRecords(spans["annotations"])}
        raw["categories"] = cats
    return CocoSource(
        name=label,
        where=data.source,
        sha256=data.sha256 or "",
        dataset=raw,
        image_ids=data.image_ids,
        image_records=image_records,
        cat_ids=data.category_ids[listed],
        cat_names=tuple(data.category_names[i] for i in listed.tolist()),
        cat_records=tuple(cats),
        ann_ids=data.ann_ids[ann_order],
        ann_records=ann_records,
        ann_image=data.ann_image_index[ann_order],
        ann_cat=data.category_file_index[data.ann_category_index[ann_order]],
        ann_crowd=data.iscrowd[ann_order],
    )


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
