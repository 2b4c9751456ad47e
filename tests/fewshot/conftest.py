"""Fixtures for the fewshot tests: COCO dicts shaped like `convert`'s output, files on disk, a direct recount."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np
import orjson
import pytest

CAMERAS = ("CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_FRONT_LEFT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_BACK_RIGHT")
# (prompt name, raw nuScenes name, relative frequency): cars dominate, as in nuScenes.
CLASSES = (
    ("car", "vehicle.car", 10.0),
    ("truck", "vehicle.truck", 3.0),
    ("pedestrian", "human.pedestrian.adult", 4.0),
    ("traffic cone", "movable_object.trafficcone", 2.0),
    ("bicycle", "vehicle.bicycle", 0.6),
)


def convert_like_coco(
    num_keyframes: int = 24, seed: int = 0, crowd_rate: float = 0.0, boxes_per_image: float = 2.5
) -> dict:
    """A COCO dict shaped like `convert`'s coco_train.json: six images per keyframe (one per camera) with the extra
    image fields, annotations with the extra box fields, categories 1..N with a prompt name and the raw name."""
    rng = np.random.default_rng(seed)
    weights = np.array([w for _, _, w in CLASSES])
    weights = weights / weights.sum()
    images, annotations = [], []
    ann_id = 1
    for k in range(num_keyframes):
        sample_token = f"sample{k:04d}"
        for j, cam in enumerate(CAMERAS):
            image_id = k * len(CAMERAS) + j + 1
            images.append(
                {
                    "id": image_id,
                    "file_name": f"images/{sample_token}/{cam}.png",
                    "width": 1600,
                    "height": 900,
                    "sample_token": sample_token,
                    "sample_data_token": f"sd{image_id:06d}",
                    "camera": cam,
                    "timestamp": 1_533_000_000_000_000 + k * 500_000 + j,
                    "cam_intrinsic": [[1266.4, 0.0, 816.3], [0.0, 1266.4, 491.5], [0.0, 0.0, 1.0]],
                }
            )
            for _ in range(int(rng.poisson(boxes_per_image))):
                x, y = float(rng.uniform(0, 1400)), float(rng.uniform(0, 800))
                w, h = float(rng.uniform(5, 200)), float(rng.uniform(5, 100))
                annotations.append(
                    {
                        "id": ann_id,
                        "image_id": image_id,
                        "category_id": int(rng.choice(len(CLASSES), p=weights)) + 1,
                        "bbox": [round(x, 2), round(y, 2), round(w, 2), round(h, 2)],
                        "area": round(w * h, 2),
                        "iscrowd": int(rng.random() < crowd_rate),
                        "sample_annotation_token": f"sa{ann_id:06d}",
                        "instance_token": f"inst{int(rng.integers(0, 200)):04d}",
                        "visibility": round(float(rng.uniform(0.2, 1.0)), 3),
                        "num_points": int(rng.integers(1, 400)),
                        "depth": round(float(rng.uniform(2, 60)), 3),
                        "box3d": [round(float(v), 3) for v in rng.normal(size=11)],
                    }
                )
                ann_id += 1
    categories = [
        {"id": i + 1, "name": name, "nuscenes_name": raw, "supercategory": raw.split(".")[0]}
        for i, (name, raw, _) in enumerate(CLASSES)
    ]
    return {
        "info": {"description": "convert-shaped test data", "version": "test"},
        "licenses": [{"id": 1, "name": "test"}],
        "images": images,
        "annotations": annotations,
        "categories": categories,
    }


@pytest.fixture
def convert_coco():
    return convert_like_coco


@pytest.fixture
def write_coco(tmp_path):
    """write_coco(dict, name="coco_train.json") -> path of the file written under tmp_path."""

    def write(data, name: str = "coco_train.json") -> Path:
        path = tmp_path / name
        path.write_bytes(orjson.dumps(data))
        return path

    return write


def recount_unlabeled(source: dict, split: dict) -> Counter:
    """Non-crowd boxes of each split image's source image that the split image does not carry, by category id.

    A plain re-count from the two files (independent of the sampler's arrays): the manifest must agree with it."""
    by_image: dict[int, list[dict]] = {}
    for ann in source["annotations"]:
        by_image.setdefault(ann["image_id"], []).append(ann)
    carried: dict[int, set[int]] = {}
    for ann in split["annotations"]:
        carried.setdefault(ann["image_id"], set()).add(ann["id"])
    missing: Counter = Counter()
    for img in split["images"]:
        source_id = img.get("source_image_id", img["id"])
        have = carried.get(img["id"], set())
        for ann in by_image.get(source_id, []):
            if not ann.get("iscrowd", 0) and ann["id"] not in have:
                missing[ann["category_id"]] += 1
    return missing


@pytest.fixture
def recount():
    return recount_unlabeled
