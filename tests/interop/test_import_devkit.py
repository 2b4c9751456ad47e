"""The official nuscenes-devkit loads `pointglip import av2|kitti` dataroots unchanged and agrees with them:
same samples, keyframe channels and annotations, the same lidar -> camera chains, and `num_lidar_pts` equal to the
devkit's own points_in_box count in the sweep."""

from __future__ import annotations

import numpy as np
import pytest

from pointglip_data.nuscenes import open_dataset
from tests.importers.conftest import av2_root, av2_source, kitti_root, kitti_source  # noqa: F401 - fixtures
from tests.interop.test_devkit_interop import run_dump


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
