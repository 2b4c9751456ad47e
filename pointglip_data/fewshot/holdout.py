"""The validation hold-out: a set of images no training split may touch, and the overlap check that proves it.

Two sources: `--val-images N` samples whole units (at least N images) from the source file with its own seed, so
the same hold-out serves every training seed; `--val-split FILE` names a COCO file whose images (matched by
`val_key`, and by the `group_by` field when grouping) are removed from the training pool.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from pointglip_data.errors import PointglipError, UsageError
from pointglip_data.fewshot.coco import CocoSource, load_coco
from pointglip_data.fewshot.config import FewshotConfig
from pointglip_data.fewshot.protocols import STREAM_VALIDATION, hold_out, unit_order


@dataclass(frozen=True, eq=False)
class Holdout:
    """pool: (U,) bool units training may use. held_images: (N,) bool source images in the hold-out.
    val_keys: values of `key` that identify held-out images; val_groups: held-out values of the grouping field.
    record: what the manifest says about the hold-out."""

    pool: np.ndarray
    held_images: np.ndarray
    key: str
    val_keys: frozenset[Any]
    val_groups: frozenset[Any] | None
    record: dict[str, Any]


def no_holdout(num_units: int, num_images: int) -> Holdout:
    return Holdout(
        pool=np.ones(num_units, dtype=bool),
        held_images=np.zeros(num_images, dtype=bool),
        key="id",
        val_keys=frozenset(),
        val_groups=None,
        record={},
    )


def make_holdout(src: CocoSource, config: FewshotConfig, unit_of_image: np.ndarray, unit_keys: list[Any]) -> Holdout:
    """The hold-out the settings ask for (or none)."""
    num_units = len(unit_keys)
    if config.val_images is not None:
        return _sampled_holdout(src, config, unit_of_image, num_units, unit_keys)
    if config.val_split is not None:
        return _file_holdout(src, config, unit_of_image, unit_keys)
    return no_holdout(num_units, src.num_images)


def _sampled_holdout(
    src: CocoSource, config: FewshotConfig, unit_of_image: np.ndarray, num_units: int, unit_keys: list[Any]
) -> Holdout:
    n = int(config.val_images)
    if n >= src.num_images:
        raise UsageError(f"--val-images {n}: {src.where} has only {src.num_images} images, none would be left to train on")
    images_per_unit = np.bincount(unit_of_image, minlength=num_units)
    order = unit_order(config.val_seed, (STREAM_VALIDATION,), np.arange(num_units))
    held_units = np.zeros(num_units, dtype=bool)
    held_units[order[hold_out(order, images_per_unit, n)]] = True
    if held_units.all():
        raise UsageError(f"--val-images {n}: holding out whole '{config.group_by}' groups leaves no training images")
    held_images = held_units[unit_of_image]
    groups = frozenset(unit_keys[u] for u in np.flatnonzero(held_units)) if config.group_by else None
    record = {
        "mode": "sampled",
        "file": "val.json",
        "requested_images": n,
        "images": int(held_images.sum()),
        "units": int(held_units.sum()),
        "seed": config.val_seed,
        "key": "id",
        "excluded_images": int(held_images.sum()),
    }
    ids = frozenset(int(i) for i in src.image_ids[held_images])
    return Holdout(~held_units, held_images, "id", ids, groups, record)


def _file_holdout(src: CocoSource, config: FewshotConfig, unit_of_image: np.ndarray, unit_keys: list[Any]) -> Holdout:
    val = load_coco(config.val_split)
    key = config.val_key
    val_keys = frozenset(val.image_field(key))
    src_keys = src.image_field(key)
    held_images = np.fromiter((k in val_keys for k in src_keys), dtype=bool, count=src.num_images)
    held_units = np.zeros(len(unit_keys), dtype=bool)
    held_units[unit_of_image[held_images]] = True
    val_groups = None
    if config.group_by:
        val_groups = frozenset(val.image_field(config.group_by))
        held_units |= np.fromiter((k in val_groups for k in unit_keys), dtype=bool, count=len(unit_keys))
    if held_units.all():
        raise UsageError(f"--val-split {config.val_split}: every image of {src.where} is in the validation set")
    excluded = held_units[unit_of_image]
    record = {
        "mode": "file",
        "file": config.val_split.name,
        "sha256": val.sha256,
        "images": val.num_images,
        "key": key,
        "matched_images": int(held_images.sum()),
        "excluded_images": int(excluded.sum()),
    }
    return Holdout(~held_units, excluded, key, val_keys, val_groups, record)


def overlap(
    src: CocoSource, holdout: Holdout, split_images: np.ndarray, unit_of_image: np.ndarray, unit_keys: list[Any]
) -> dict[str, int | None]:
    """Count the split's images ((N,) bool) that are in the hold-out, by key and by group; raises if any is."""
    if not holdout.record:
        return {"images": None, "groups": None}
    if holdout.key == "id":
        keys = src.image_ids[split_images].tolist()
    else:
        field = src.image_field(holdout.key)
        keys = [field[i] for i in np.flatnonzero(split_images)]
    images = sum(1 for k in keys if k in holdout.val_keys)
    groups = None
    if holdout.val_groups is not None:
        units = np.unique(unit_of_image[split_images])
        groups = sum(1 for u in units if unit_keys[u] in holdout.val_groups)
    if images or groups:
        raise PointglipError(
            f"internal error: a training split shares {images} images and {groups or 0} groups with the validation set"
        )
    return {"images": images, "groups": groups}
