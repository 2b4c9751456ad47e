"""The official nuscenes-devkit loads `pointglip import av2|kitti` dataroots unchanged and agrees with them:
same samples, keyframe channels and annotations, the same lidar -> camera chains, and `num_lidar_pts` equal to the
devkit's own points_in_box count in the sweep."""

from __future__ import annotations

import numpy as np
import pytest

from pointglip_data.convert import ConvertConfig, convert_dataset
from pointglip_data.lift import lift_dataset
from pointglip_data.nuscenes import open_dataset
from tests.importers.conftest import av2_root, av2_source, kitti_root, kitti_source  # noqa: F401 - fixtures
from tests.importers.test_import_pipeline import nuscenes_priors, oracle
from tests.interop.test_devkit_interop import run_dump
from tests.interop.test_lift_devkit import check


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
