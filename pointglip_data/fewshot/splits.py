"""`make_splits(coco, config)`: run the protocol for every (K or p, seed) and assemble each split as a COCO dict
plus its manifest entry (boxes per class, classes short of K, unlabeled objects, overshoot, hold-out overlap).

A split is described by two arrays over sampling units before it becomes COCO: `unit_taken` (U,) bool and
`labels` (U, C) bool, "the split carries class c's boxes in unit u". Everything written follows from them.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from pointglip_data import __version__
from pointglip_data.errors import PointglipWarning, UsageError
from pointglip_data.fewshot.coco import CocoSource, box_counts, group_images, load_coco
from pointglip_data.fewshot.config import SAMPLER_VERSION, FewshotConfig, format_percent
from pointglip_data.fewshot.holdout import Holdout, make_holdout, overlap
from pointglip_data.fewshot.protocols import (
    STREAM_IMAGES,
    STREAM_INSTANCES,
    STREAM_PERCENT,
    first_k_per_class,
    percent_count,
    take_instances,
    take_percent,
    unit_order,
)
from pointglip_data.io.gc import gc_paused

MANIFEST_FORMAT = "pointglip-splits"
MANIFEST_VERSION = 1


@dataclass(frozen=True, eq=False)
class Split:
    """One training split: `coco` is the COCO dict to write as `<name>.json`; `stats` its manifest entry."""

    name: str
    protocol: str
    value: int | float
    seed: int
    coco: dict[str, Any]
    stats: dict[str, Any]

    @property
    def file_name(self) -> str:
        return f"{self.name}.json"

    def __repr__(self) -> str:  # the COCO dict would flood a REPL
        c = self.coco
        return (
            f"Split({self.name!r}: {len(c['images'])} images, {len(c['annotations'])} annotations, "
            f"{len(c['categories'])} categories)"
        )


@dataclass(frozen=True, eq=False)
class SplitsResult:
    """Every split of one run, the validation set (a COCO dict when sampled with `val_images`), and the warnings."""

    config: FewshotConfig
    source: CocoSource
    splits: tuple[Split, ...]
    validation: dict[str, Any] | None
    validation_record: dict[str, Any]
    warnings: tuple[str, ...]
    pool_units: int
    num_units: int

    def __repr__(self) -> str:  # short: the splits' COCO dicts would flood a REPL
        names = ", ".join(s.name for s in self.splits[:4]) + (", ..." if len(self.splits) > 4 else "")
        val = "" if self.validation is None else f", validation {len(self.validation['images'])} images"
        return f"SplitsResult({len(self.splits)} splits: {names}{val}; {len(self.warnings)} warnings)"

    def __getitem__(self, name: str) -> Split:
        for split in self.splits:
            if split.name == name or split.file_name == name:
                return split
        raise KeyError(name)

    def manifest(self, file_hashes: Mapping[str, str] | None = None) -> dict[str, Any]:
        """The splits_manifest.json content; `file_hashes` (file name -> SHA-256) fills each split's `sha256`."""
        hashes = file_hashes or {}
        src = self.source
        splits = [{"file": s.file_name, "sha256": hashes.get(s.file_name), **s.stats} for s in self.splits]
        validation = dict(self.validation_record) if self.validation_record else None
        if validation is not None and validation.get("mode") == "sampled":
            validation["sha256"] = hashes.get("val.json")
        return {
            "format": MANIFEST_FORMAT,
            "version": MANIFEST_VERSION,
            "sampler_version": SAMPLER_VERSION,
            "pointglip_data_version": __version__,
            "source": {
                "file": src.name,
                "sha256": src.sha256,
                "images": src.num_images,
                "annotations": len(src.ann_records),
                "crowd_annotations": int(src.ann_crowd.sum()),
                "categories": src.num_classes,
                "units": self.num_units,
                "pool_units": self.pool_units,
            },
            "config": self.config.to_record(),
            "validation": validation,
            "warnings": list(self.warnings),
            "splits": splits,
        }


def make_splits(coco: str | os.PathLike[str] | Mapping[str, Any] | CocoSource, config: FewshotConfig) -> SplitsResult:
    """Make every split the settings ask for from a COCO file (path, parsed dict or CocoSource). Pure: writes nothing.

    Short classes are warned about (PointglipWarning) or, with `config.strict`, raise UsageError.
    """
    src = load_coco(coco)
    with gc_paused():
        return _make_splits(src, config)


def _make_splits(src: CocoSource, config: FewshotConfig) -> SplitsResult:
    if src.num_classes == 0:
        raise UsageError(f"{src.where}: the file has no categories, nothing to sample")
    unit_of_image, unit_keys = group_images(src, config.group_by)
    counts = box_counts(src, unit_of_image, len(unit_keys))
    holdout = make_holdout(src, config)
    pool = holdout.pool(unit_of_image, len(unit_keys))
    record = {**holdout.record, "excluded_images": int((~pool[unit_of_image]).sum())} if holdout.record else {}
    notes: list[str] = []
    targets = _target_classes(src, config, counts[pool], bool(record), notes)
    ctx = _Context(
        src, config, unit_of_image, unit_keys, counts, targets, holdout, pool, record, *_annotation_index(src)
    )

    splits: list[Split] = []
    for seed in config.seeds:
        if config.protocol == "instances":
            splits.extend(_instances_splits(ctx, seed))
        elif config.protocol == "images":
            splits.extend(_images_splits(ctx, seed))
        else:
            splits.extend(_percent_splits(ctx, seed))
    splits.sort(key=lambda s: (s.value, s.seed))

    for split in splits:
        msg = _short_message(split)
        if msg is None:
            continue
        if config.strict:
            raise UsageError(f"{msg}; drop --strict to accept this")
        notes.append(msg)
    for note in notes:
        warnings.warn(note, PointglipWarning, stacklevel=3)
    validation = _validation_coco(ctx) if record.get("mode") == "sampled" else None
    return SplitsResult(
        config=config,
        source=src,
        splits=tuple(splits),
        validation=validation,
        validation_record=record,
        warnings=tuple(notes),
        pool_units=int(pool.sum()),
        num_units=len(unit_keys),
    )


@dataclass(frozen=True, eq=False)
class _Context:
    src: CocoSource
    config: FewshotConfig
    unit_of_image: np.ndarray  # (N,) int64
    unit_keys: list[Any]  # U keys
    counts: np.ndarray  # (U, C) int64 non-crowd boxes
    targets: np.ndarray  # (T,) int64 category indices sampled
    holdout: Holdout
    pool: np.ndarray  # (U,) bool units training may use
    validation_record: dict[str, Any]  # the hold-out as the manifest and info blocks record it ({} without one)
    anns_by_image: np.ndarray  # (M,) int64 annotation indices grouped by image (stable: ascending within an image)
    image_ann_start: np.ndarray  # (N + 1,) int64: image i's annotations are anns_by_image[start[i]:start[i + 1]]

    @property
    def num_units(self) -> int:
        return len(self.unit_keys)

    def annotations_of(self, images: np.ndarray) -> np.ndarray:
        """Indices (ascending, i.e. annotation id order) of every annotation of `images` ((n,) int64 indices)."""
        starts = self.image_ann_start[images]
        lengths = self.image_ann_start[images + 1] - starts
        run_start = np.repeat(starts - np.cumsum(lengths) + lengths, lengths)
        return np.sort(self.anns_by_image[run_start + np.arange(int(lengths.sum()))])


def _annotation_index(src: CocoSource) -> tuple[np.ndarray, np.ndarray]:
    order = np.argsort(src.ann_image, kind="stable")
    starts = np.searchsorted(src.ann_image[order], np.arange(src.num_images + 1))
    return order.astype(np.int64), starts.astype(np.int64)


def _target_classes(
    src: CocoSource, config: FewshotConfig, pool_counts: np.ndarray, held: bool, notes: list[str]
) -> np.ndarray:
    """Category indices to sample, from `--classes` (names or ids) or all; empty ones fail or are skipped."""
    if config.classes is None:
        targets = np.arange(src.num_classes, dtype=np.int64)
    else:
        by_name = {n: i for i, n in enumerate(src.cat_names)}
        by_id = {str(int(c)): i for i, c in enumerate(src.cat_ids)}
        chosen = []
        for token in config.classes:
            idx = by_name.get(token, by_id.get(token))
            if idx is None:
                known = ", ".join(src.cat_names[:30]) + (", ..." if src.num_classes > 30 else "")
                raise UsageError(f"--classes: unknown class '{token}' in {src.name} (known: {known})")
            chosen.append(idx)
        targets = np.array(sorted(set(chosen)), dtype=np.int64)
    if config.protocol == "percent" and not config.stratify:
        return targets
    boxes = pool_counts.sum(axis=0)[targets]
    empty = targets[boxes == 0]
    if len(empty):
        where = " outside the validation hold-out" if held else ""
        described = ", ".join(f"'{src.cat_names[c]}' (id {int(src.cat_ids[c])})" for c in empty)
        if not config.skip_empty_classes:
            raise UsageError(
                f"{src.where}: category {described} has no non-crowd boxes{where}; "
                "leave it out with --classes or pass --skip-empty-classes"
            )
        notes.append(f"skipping {len(empty)} empty categor{'y' if len(empty) == 1 else 'ies'}: {described}")
        targets = targets[boxes > 0]
        if not len(targets):
            raise UsageError(f"{src.where}: every sampled category is empty{where}")
    return targets


def _instances_splits(ctx: _Context, seed: int) -> list[Split]:
    cfg = ctx.config
    taken_by_class: dict[int, np.ndarray] = {}
    orders: dict[int, np.ndarray] = {}
    out = []
    candidates = {c: np.flatnonzero(ctx.pool & (ctx.counts[:, c] > 0)) for c in ctx.targets.tolist()}
    for k in cfg.shots:
        labels = np.zeros((ctx.num_units, ctx.src.num_classes), dtype=bool)
        for c in ctx.targets.tolist():
            cat_id = int(ctx.src.cat_ids[c])
            if cfg.nested:
                if c not in orders:
                    orders[c] = unit_order(seed, (STREAM_INSTANCES, cat_id), candidates[c])
                taken, _ = take_instances(ctx.counts[:, c], orders[c], k, taken_by_class.get(c))
                taken_by_class[c] = taken
            else:
                order = unit_order(seed, (STREAM_INSTANCES, cat_id, k), candidates[c])
                taken, _ = take_instances(ctx.counts[:, c], order, k)
            labels[:, c] = taken
        out.append(_assemble(ctx, "instances", k, seed, np.asarray(labels.any(axis=1)), labels))
    return out


def _images_splits(ctx: _Context, seed: int) -> list[Split]:
    cfg = ctx.config
    candidates = np.flatnonzero(ctx.pool & (ctx.counts[:, ctx.targets].sum(axis=1) > 0))
    out = []
    for k in cfg.shots:
        stream = (STREAM_IMAGES,) if cfg.nested else (STREAM_IMAGES, k)
        order = unit_order(seed, stream, candidates)
        presence = ctx.counts[order][:, ctx.targets] > 0
        unit_taken = np.zeros(ctx.num_units, dtype=bool)
        unit_taken[order[first_k_per_class(presence, k)]] = True
        out.append(_assemble(ctx, "images", k, seed, unit_taken, _all_targets(ctx, unit_taken)))
    return out


def _percent_splits(ctx: _Context, seed: int) -> list[Split]:
    cfg = ctx.config
    candidates = np.flatnonzero(ctx.pool)
    out = []
    for p in cfg.percents:
        stream = (STREAM_PERCENT,) if cfg.nested else (STREAM_PERCENT, int(round(float(p) * 1e6)))
        order = unit_order(seed, stream, candidates)
        presence = ctx.counts[order][:, ctx.targets] > 0 if cfg.stratify else None
        requested = percent_count(len(order), p)
        chosen = take_percent(order, requested, presence)
        unit_taken = np.zeros(ctx.num_units, dtype=bool)
        unit_taken[order[chosen]] = True
        out.append(_assemble(ctx, "percent", p, seed, unit_taken, _all_targets(ctx, unit_taken), requested))
    return out


def _all_targets(ctx: _Context, unit_taken: np.ndarray) -> np.ndarray:
    labels = np.zeros((ctx.num_units, ctx.src.num_classes), dtype=bool)
    labels[np.ix_(unit_taken, ctx.targets)] = True
    return labels


def split_name(protocol: str, value: int | float, seed: int) -> str:
    """File stem of a split: instances_10shot_seed3, images_10shot_seed3, percent_5_seed0."""
    if protocol == "percent":
        return f"percent_{format_percent(value)}_seed{seed}"
    return f"{protocol}_{int(value)}shot_seed{seed}"


def _assemble(
    ctx: _Context,
    protocol: str,
    value: int | float,
    seed: int,
    unit_taken: np.ndarray,
    labels: np.ndarray,
    requested_units: int | None = None,
) -> Split:
    """Turn (unit_taken (U,) bool, labels (U, C) bool) into the split's COCO dict and manifest entry."""
    src, cfg = ctx.src, ctx.config
    target_only = protocol == "instances" and cfg.multi_class == "target-only"
    name = split_name(protocol, value, seed)

    image_taken = unit_taken[ctx.unit_of_image]  # (N,)
    images = np.flatnonzero(image_taken)  # (n,) the split's source images
    anns = ctx.annotations_of(images)  # (m,) their annotations, in id order
    ann_image, ann_cat, ann_crowd = src.ann_image[anns], src.ann_cat[anns], src.ann_crowd[anns]
    labels_of_image = labels[ctx.unit_of_image[images]]  # (n, C): the classes each split image carries
    ann_labeled = labels[ctx.unit_of_image[ann_image], ann_cat]  # (m,)
    boxes = ~ann_crowd & ann_labeled
    crowd = ann_crowd & ann_labeled if target_only else ann_crowd
    if target_only:
        # Each (image, class) entry leaves out the image's boxes of every other class, labeled elsewhere or not.
        entries_of_image = np.zeros(src.num_images, dtype=np.int64)
        entries_of_image[images] = labels_of_image.sum(axis=1)
        unlabeled_weight = np.where(ann_crowd, 0, entries_of_image[ann_image] - ann_labeled)
    else:
        unlabeled_weight = (~ann_crowd & ~ann_labeled).astype(np.int64)

    classes = _class_entries(
        ctx, protocol, value, unit_taken, ann_image[boxes], ann_cat[boxes], ann_cat[crowd], ann_cat, unlabeled_weight
    )
    short_names = [c["name"] for c in classes if c["short"]]

    num_entries = int(labels_of_image.sum()) if target_only else len(images)
    stats = {
        "name": name,
        "protocol": protocol,
        "multi_class": cfg.multi_class if protocol == "instances" else None,
        "k": int(value) if protocol != "percent" else None,
        "percent": value if protocol == "percent" else None,
        "seed": seed,
        "images": len(images),
        "entries": num_entries,
        "units": int(unit_taken.sum()),
        "annotations": int(boxes.sum() + crowd.sum()),
        "boxes": int(boxes.sum()),
        "crowd": int(crowd.sum()),
        "classes_short": short_names,
        "unlabeled_objects": int(sum(c["unlabeled"] for c in classes)),
        "overshoot": int(sum(e["overshoot"] or 0 for e in classes)) if protocol == "images" else None,
        "requested_units": requested_units,
        "validation_overlap": overlap(src, ctx.holdout, images),
        "classes": classes,
    }
    info = _info_block(ctx, name, protocol, value, seed)
    kept = anns[boxes | crowd]
    if target_only:
        image_records, ann_records = _target_only_records(src, images, labels_of_image, kept)
    else:
        image_records = [src.image_records[i] for i in images.tolist()]
        ann_records = [src.ann_records[j] for j in kept.tolist()]
    return Split(name, protocol, value, seed, _coco_dict(src, info, image_records, ann_records), stats)


def _class_entries(
    ctx: _Context,
    protocol: str,
    value: int | float,
    unit_taken: np.ndarray,
    box_image: np.ndarray,
    box_cat: np.ndarray,
    crowd_cat: np.ndarray,
    ann_cat: np.ndarray,
    unlabeled_weight: np.ndarray,
) -> list[dict[str, Any]]:
    """Per category: kept boxes, images holding them, taken units holding the class, crowd boxes, unlabeled objects,
    and for sampled classes the shortfall against K (and the overshoot of the images protocol).

    box_image, box_cat: image and category index of each kept box; crowd_cat: of each kept crowd box; ann_cat,
    unlabeled_weight: category of each annotation of the split's images and how many entries leave it out."""
    src = ctx.src
    C = src.num_classes
    boxes_per_class = np.bincount(box_cat, minlength=C)
    crowd_per_class = np.bincount(crowd_cat, minlength=C)
    unlabeled_per_class = np.bincount(ann_cat, weights=unlabeled_weight, minlength=C).astype(np.int64)
    image_class_pairs = np.unique(box_image * C + box_cat)
    images_per_class = np.bincount(image_class_pairs % C, minlength=C)
    units_per_class = (ctx.counts[unit_taken] > 0).sum(axis=0)
    is_target = np.zeros(C, dtype=bool)
    is_target[ctx.targets] = True
    has_k = protocol != "percent"
    entries = []
    for c in range(C):
        entry: dict[str, Any] = {
            "id": int(src.cat_ids[c]),
            "name": src.cat_names[c],
            "sampled": bool(is_target[c]),
            "target": int(value) if (is_target[c] and has_k) else None,
            "boxes": int(boxes_per_class[c]),
            "images": int(images_per_class[c]),
            "units": int(units_per_class[c]),
            "crowd": int(crowd_per_class[c]),
            "unlabeled": int(unlabeled_per_class[c]),
            "short": None,
            "overshoot": None,
        }
        if is_target[c] and has_k:
            # K counts boxes (instances) or the taken units that hold the class (images, as GLIP counts).
            reached = entry["boxes"] if protocol == "instances" else entry["units"]
            entry["short"] = max(0, int(value) - reached)
            if protocol == "images":
                entry["overshoot"] = max(0, reached - int(value))
        entries.append(entry)
    return entries


def _target_only_records(
    src: CocoSource, images: np.ndarray, labels_of_image: np.ndarray, kept: np.ndarray
) -> tuple[list[dict], list[dict]]:
    """TFA's layout in one file: one image entry per (image, class), ids renumbered 1..E in (image id, category)
    order, each carrying `source_image_id` and `target_category_id`; annotations keep their ids.

    images: (n,) source image indices; labels_of_image: (n, C) bool; kept: annotation indices to write."""
    row, cat_idx = np.nonzero(labels_of_image)
    entry_id = np.zeros(labels_of_image.shape, dtype=np.int64)
    entry_id[row, cat_idx] = np.arange(1, len(row) + 1)
    image_records = []
    for new_id, i, c in zip(range(1, len(row) + 1), images[row].tolist(), cat_idx.tolist()):
        rec = src.image_records[i]
        image_records.append(
            {**rec, "id": new_id, "source_image_id": rec["id"], "target_category_id": int(src.cat_ids[c])}
        )
    row_of_image = np.zeros(src.num_images, dtype=np.int64)
    row_of_image[images] = np.arange(len(images))
    new_image_ids = entry_id[row_of_image[src.ann_image[kept]], src.ann_cat[kept]].tolist()
    ann_records = [{**src.ann_records[j], "image_id": e} for j, e in zip(kept.tolist(), new_image_ids)]
    return image_records, ann_records


def _info_block(ctx: _Context, name: str, protocol: str, value: int | float, seed: int) -> dict[str, Any]:
    src, cfg = ctx.src, ctx.config
    return {
        "description": f"pointglip fewshot split {name}",
        "protocol": protocol,
        "multi_class": cfg.multi_class if protocol == "instances" else None,
        "k": int(value) if protocol != "percent" else None,
        "percent": value if protocol == "percent" else None,
        "seed": seed,
        "nested": cfg.nested,
        "stratify": cfg.stratify if protocol == "percent" else None,
        "group_by": cfg.group_by,
        "classes": [src.cat_names[c] for c in ctx.targets.tolist()],
        "sampler_version": SAMPLER_VERSION,
        "pointglip_data_version": __version__,
        "source_file": src.name,
        "source_sha256": src.sha256,
        "source_info": src.dataset.get("info"),
        "validation": dict(ctx.validation_record) if ctx.validation_record else None,
    }


def _coco_dict(src: CocoSource, info: dict, images: list, annotations: list) -> dict[str, Any]:
    extra = {k: v for k, v in src.dataset.items() if k not in ("info", "images", "annotations", "categories")}
    return {"info": info, **extra, "images": images, "annotations": annotations, "categories": list(src.cat_records)}


def _validation_coco(ctx: _Context) -> dict[str, Any]:
    """val.json for a sampled hold-out: its images with every annotation (all classes, crowd included)."""
    src = ctx.src
    held = ctx.holdout.held_images
    info = {
        "description": "pointglip fewshot validation hold-out",
        "protocol": "validation",
        "seed": ctx.config.val_seed,
        "group_by": ctx.config.group_by,
        "sampler_version": SAMPLER_VERSION,
        "pointglip_data_version": __version__,
        "source_file": src.name,
        "source_sha256": src.sha256,
        "source_info": src.dataset.get("info"),
        "validation": dict(ctx.validation_record),
    }
    images = [src.image_records[i] for i in np.flatnonzero(held).tolist()]
    annotations = [src.ann_records[j] for j in np.flatnonzero(held[src.ann_image]).tolist()]
    return _coco_dict(src, info, images, annotations)


def _short_message(split: Split) -> str | None:
    stats = split.stats
    if split.protocol == "percent":
        if stats["units"] <= stats["requested_units"]:
            return None
        group_by = split.coco["info"]["group_by"]
        unit = f"'{group_by}' groups" if group_by else "images"
        return (
            f"{split.name}: keeping one image of every class takes {stats['units']} {unit}, "
            f"more than the {stats['requested_units']} that make {format_percent(split.value)}%"
        )
    short = [c for c in stats["classes"] if c["short"]]
    if not short:
        return None
    unit = "instances" if split.protocol == "instances" else "images"
    got = ", ".join(f"{c['name']} {c['target'] - c['short']}/{c['target']}" for c in short)
    return f"{split.name}: {len(short)} class(es) short of K={split.value} {unit}: {got}"
