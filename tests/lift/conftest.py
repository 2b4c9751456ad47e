"""A small synthetic dataroot with sweeps (2 scenes: train and val) converted once, and oracle detections."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import pytest


@dataclass
class LiftData:
    root: Path
    version: str
    convert: Path
    oracle: Path  # val ground-truth 2D boxes as detections, score 1
    coco_val: dict


def oracle_detections(coco: dict) -> list[dict]:
    return [
        {"image_id": a["image_id"], "category_id": a["category_id"], "bbox": a["bbox"], "score": 1.0}
        for a in coco["annotations"]
    ]


@pytest.fixture(scope="session")
def lift_data(tmp_path_factory) -> LiftData:
    from pointglip_data.convert import ConvertConfig, convert_dataset
    from pointglip_data.synth import SynthConfig, generate

    base = tmp_path_factory.mktemp("lift")
    root = base / "data"
    generate(SynthConfig(scenes=2, samples_per_scene=3, camera_images=False, objects_per_scene=40, seed=3), root)
    conv = base / "conv"
    convert_dataset(root, "v1.0-synth", conv, ConvertConfig(scale=0.25, classes="detection", interp_points=0))
    coco_val = json.loads((conv / "coco_val.json").read_text())
    oracle = base / "oracle_val.json"
    oracle.write_text(json.dumps(oracle_detections(coco_val)))
    return LiftData(root, "v1.0-synth", conv, oracle, coco_val)
