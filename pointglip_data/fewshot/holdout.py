"""The validation hold-out: a set of images no training split may touch, and the overlap check that proves it.

Two sources: `--val-images N` samples whole groups (at least N images) from the source file with its own seed, so
the same hold-out serves every training seed; `--val-split FILE` names a COCO file whose images (matched by
`val_key`, and by the grouping field when grouping) are removed from the training pool. The hold-out groups by
`val_group_by` (default: `group_by`), so it can keep whole keyframes out while the splits sample single images.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from pointglip_data.errors import PointglipError, UsageError
from pointglip_data.fewshot.coco import CocoSource, group_images, load_coco
from pointglip_data.fewshot.config import FewshotConfig
from pointglip_data.fewshot.protocols import STREAM_VALIDATION, hold_out, unit_order


@dataclass(frozen=True, eq=False)
class Holdout:
    """held_images: (N,) bool source images in the hold-out (or kept out with it).
    val_keys: values of `key` that identify held-out images; val_groups: held-out values of `group_field`.
    record: what the manifest says about the hold-out."""

    held_images: np.ndarray
    key: str
    val_keys: frozenset[Any]
    group_field: str | None
    val_groups: frozenset[Any] | None
    record: dict[str, Any]
    source_keys: list[Any] | None = None  # `key` of every source image (id order); None when the key is the id
    source_groups: list[Any] | None = None  # `group_field` of every source image

    def pool(self, unit_of_image: np.ndarray, num_units: int) -> np.ndarray:
        """(U,) bool sampling units that hold no held-out image: the only units training may use."""
        touched = np.bincount(unit_of_image[self.held_images], minlength=num_units)
        return touched == 0


def make_holdout(src: CocoSource, config: FewshotConfig) -> Holdout:
    """The hold-out the settings ask for (or an empty one). It groups by `val_group_by`, else by `group_by`."""
    field = config.val_group_by or config.group_by
    if config.val_images is not None:
        return _sampled_holdout(src, config, field)
    if config.val_split is not None:
        return _file_holdout(src, config, field)
    return Holdout(np.zeros(src.num_images, dtype=bool), "id", frozenset(), None, None, {})


def _sampled_holdout(src: CocoSource, config: FewshotConfig, field: str | None) -> Holdout:
    assert config.val_images is not None  # the caller picked this mode because it is set
    n = int(config.val_images)
    if n >= src.num_images:
        raise UsageError(
            f"--val-images {n}: {src.where} has only {src.num_images} images, none would be left to train on"
        )
    unit_of_image, unit_keys = group_images(src, field)
    num_units = len(unit_keys)
    images_per_unit = np.bincount(unit_of_image, minlength=num_units)
    order = unit_order(config.val_seed, (STREAM_VALIDATION,), np.arange(num_units))
    held_units = np.zeros(num_units, dtype=bool)
    held_units[order[hold_out(order, images_per_unit, n)]] = True
    if held_units.all():
        raise UsageError(f"--val-images {n}: holding out whole '{field}' groups leaves no training images")
    held_images = held_units[unit_of_image]
    groups = frozenset(unit_keys[u] for u in np.flatnonzero(held_units)) if field else None
    source_groups = src.image_field(field) if field else None
    record = {
        "mode": "sampled",
        "file": "val.json",
        "requested_images": n,
        "images": int(held_images.sum()),
        "units": int(held_units.sum()),
        "group_by": field,
        "seed": config.val_seed,
        "key": "id",
    }
    ids = frozenset(int(i) for i in src.image_ids[held_images])
    return Holdout(held_images, "id", ids, field, groups, record, None, source_groups)


def _file_holdout(src: CocoSource, config: FewshotConfig, field: str | None) -> Holdout:
    assert config.val_split is not None  # the caller picked this mode because it is set
    val = load_coco(config.val_split)
    key = config.val_key
    val_keys = frozenset(val.image_field(key))
    src_keys = src.image_field(key)
    matched = np.fromiter((k in val_keys for k in src_keys), dtype=bool, count=src.num_images)
    held = matched.copy()
    val_groups = source_groups = None
    if field:
        # A validation keyframe keeps all of its images out, also those the validation file does not list.
        val_groups = frozenset(val.image_field(field))
        source_groups = src.image_field(field)
        held |= np.fromiter((g in val_groups for g in source_groups), dtype=bool, count=src.num_images)
    if held.all():
        raise UsageError(f"--val-split {config.val_split}: every image of {src.where} is in the validation set")
    record = {
        "mode": "file",
        "file": config.val_split.name,
        "sha256": val.sha256,
        "images": val.num_images,
        "group_by": field,
        "key": key,
        "matched_images": int(matched.sum()),
    }
    return Holdout(held, key, val_keys, field, val_groups, record, src_keys, source_groups)


def overlap(src: CocoSource, holdout: Holdout, split_images: np.ndarray) -> dict[str, int | None]:
    """Count the split's images ((n,) int64 source image indices) that are in the hold-out, by key and by group;
    raises if any is."""
    if not holdout.record:
        return {"images": None, "groups": None}
    if holdout.source_keys is None:
        keys = src.image_ids[split_images].tolist()
    else:
        keys = [holdout.source_keys[i] for i in split_images.tolist()]
    images = sum(1 for k in keys if k in holdout.val_keys)
    groups = None
    if holdout.val_groups is not None:
        assert holdout.source_groups is not None  # set together with val_groups
        groups = len({holdout.source_groups[i] for i in split_images.tolist()} & holdout.val_groups)
    if images or groups:
        raise PointglipError(
            f"internal error: a training split shares {images} images and {groups or 0} groups with the validation set"
        )
    return {"images": images, "groups": groups}
