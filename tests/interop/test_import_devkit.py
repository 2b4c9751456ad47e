"""The official nuscenes-devkit loads `pointglip import av2|kitti` dataroots unchanged and agrees with them:
same samples, keyframe channels and annotations, the same lidar -> camera chains, `num_lidar_pts` equal to the
devkit's own points_in_box count in the sweep, convert's devkit-mode 2D boxes equal to the devkit's projection
recipe, and DetectionEval scoring a lift as evaluate3d does."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from pointglip_data.convert import ConvertConfig, convert_dataset
from pointglip_data.convert.classes import RAW_PROMPT_NAMES
from pointglip_data.lift import lift_dataset
from pointglip_data.nuscenes import open_dataset
from tests.importers.conftest import av2_root, av2_source, kitti_root, kitti_source  # noqa: F401 - fixtures
from tests.importers.test_import_pipeline import nuscenes_priors, oracle
from tests.interop.test_devkit_interop import run_dump
from tests.interop.test_lift_devkit import check, devkit_python

BOXES = Path(__file__).with_name("devkit_boxes2d.py")


@pytest.mark.parametrize("which,version", [("av2", "v1.0-av2"), ("kitti", "v1.0-kitti")])
def test_the_devkit_loads_an_import(which, version, request, tmp_path):
    root = request.getfixturevalue(f"{which}_root")
    dump = run_dump(root, version, tmp_path / "dump.npz")
    reader = open_dataset(root, version)
    samples = dump["meta"]["samples"]
    assert sorted(samples) == sorted(reader.sample_tokens)
    for token, entry in samples.items():
        i = entry["index"]
        assert reader.keyframe_channels(token) == entry["data"]
        ann = reader.annotations(token)
        assert sorted(ann.tokens) == sorted(entry["anns"]) and len(ann) > 0
        kf = reader.keyframe(token)
        assert set(kf.cameras) == set(entry["image_size"])
        for cam in kf.cameras:
            np.testing.assert_allclose(kf.T_cam_from_lidar(cam), dump[f"T_{i}_{cam}"], rtol=0, atol=1e-9)
        theirs = np.array([entry["points_in_box"][t] for t in ann.tokens])
        np.testing.assert_array_equal(ann.num_lidar_pts, theirs)


@pytest.mark.slow
@pytest.mark.parametrize(
    "which,version,split", [("av2", "v1.0-av2", "av2_val"), ("kitti", "v1.0-kitti", "kitti_training")]
)
def test_the_devkit_scores_a_lift_on_an_import_as_evaluate3d(which, version, split, request, tmp_path):
    """The oracle lift on an import: the devkit's load_prediction reads it and DetectionEval (on the import's custom
    split) gives evaluate3d's mAP and NDS to 1e-9."""
    root = request.getfixturevalue(f"{which}_root")
    conv = tmp_path / "conv"
    convert_dataset(root, version, conv, ConvertConfig(scale=0.5, classes="detection"))
    dets = oracle(conv / f"coco_{split}.json", tmp_path / "dets.json")
    out = tmp_path / "boxes3d.json"
    lift_dataset(root, version, conv, dets, out, size_priors=nuscenes_priors(tmp_path / "priors.json"))
    summary = check(root, version, out, split, tmp_path)
    assert summary["mean_ap"] > 0.1


@pytest.mark.parametrize("which,version", [("av2", "v1.0-av2"), ("kitti", "v1.0-kitti")])
def test_convert_devkit_boxes_equal_the_devkits_projection_on_an_import(which, version, request, tmp_path):
    """convert --box-mode devkit (no culling, full resolution) on an import against the devkit's get_2d_boxes recipe
    run on the same tables: the same (camera image, annotation) pairs and the same boxes."""
    root = request.getfixturevalue(f"{which}_root")
    proc = subprocess.run(
        [devkit_python(), str(BOXES), str(root), version], capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    theirs = json.loads(proc.stdout.strip().splitlines()[-1])
    config = ConvertConfig(box_mode="devkit", min_visibility=0.0, min_points=0, interp_points=0, classes="raw")
    convert_dataset(root, version, tmp_path / "conv", config)
    reader = open_dataset(root, version)
    raw = {n for n in reader.category_names if n in RAW_PROMPT_NAMES}  # extension classes are not converted
    ours: dict[tuple[str, str], list[float]] = {}
    for coco_file in (tmp_path / "conv").glob("coco_*.json"):
        coco = json.loads(coco_file.read_text())
        sd_of = {im["id"]: im["sample_data_token"] for im in coco["images"]}
        for a in coco["annotations"]:
            x, y, w, h = a["bbox"]
            ours[(sd_of[a["image_id"]], a["sample_annotation_token"])] = [x, y, x + w, y + h]
    ann_cat = _annotation_categories(reader)
    want = {(sd, ann): b for sd, boxes in theirs.items() for ann, b in boxes.items() if ann_cat[ann] in raw}
    want = {k: b for k, b in want.items() if (b[2] - b[0]) * (b[3] - b[1]) > 0}  # convert drops zero-area boxes
    assert set(ours) == set(want) and len(ours) > 0
    keys = sorted(want)
    np.testing.assert_allclose(np.array([ours[k] for k in keys]), np.array([want[k] for k in keys]), atol=1e-6)


def _annotation_categories(reader) -> dict[str, str]:
    out = {}
    for token in reader.sample_tokens:
        ann = reader.annotations(token)
        out.update(zip(ann.tokens, ann.category_names))
    return out
