"""The reader on the real nuScenes fixture and on synthetic data."""

from __future__ import annotations

import numpy as np
import pytest
from pyquaternion import Quaternion

from pointglip_data.nuscenes import CAMERAS, open_dataset
from pointglip_data.nuscenes.tables import iter_record_chunks


def test_reads_real_fixture(real_fixture):
    reader = open_dataset(real_fixture, "v1.0-mini")
    assert len(reader.sample_tokens) == 2
    assert len(reader.tables["sample_annotation"]) == 124
    counts = {}
    for kf in reader.keyframes():
        points = reader.load_lidar(kf.lidar)
        assert points.dtype == np.float32 and points.shape[1] == 5
        counts[kf.token] = len(points)
        assert set(kf.cameras) == set(CAMERAS)
        for cam in kf.cameras.values():
            assert cam.intrinsic.shape == (3, 3) and (cam.width, cam.height) == (1600, 900)
    assert sorted(counts.values()) == [34688, 34784]
    total = sum(len(reader.annotations(t)) for t in reader.sample_tokens)
    assert total == 124


def test_first_annotation_matches_devkit_tutorial(real_fixture):
    # the nuScenes tutorial prints this box for sample ca9a282c (the fixture README says it was checked)
    reader = open_dataset(real_fixture, "v1.0-mini")
    ann = reader.annotations("ca9a282c9e77460f8360f564131a8af5")
    i = ann.tokens.index(reader.tables["sample_annotation"].text("token", 0))
    assert ann.category_names[i] == "human.pedestrian.adult"
    np.testing.assert_allclose(ann.size[i], [0.621, 0.669, 1.642])


def test_transforms_match_pyquaternion(real_fixture):
    reader = open_dataset(real_fixture, "v1.0-mini")
    kf = reader.keyframe(reader.sample_tokens[0])
    cam = kf.cameras["CAM_FRONT"]
    q = Quaternion(cam.calibration.rotation)
    np.testing.assert_allclose(cam.calibration.T_ego_from_sensor[:3, :3], q.rotation_matrix, atol=1e-12)
    T = kf.T_cam_from_lidar("CAM_FRONT")
    np.testing.assert_allclose(T @ np.linalg.inv(T), np.eye(4), atol=1e-12)


def test_synthetic_keyframes(tiny_synth):
    reader = open_dataset(tiny_synth, "v1.0-synth")
    assert len(reader.sample_tokens) == 2
    kf = reader.keyframe(reader.sample_tokens[0])
    points = reader.load_lidar(kf.lidar)
    assert points.shape == (32 * 1084, 5)
    assert set(np.unique(points[:, 4]).astype(int)) == set(range(32))
    # cameras are exposed a few ms before the lidar keyframe, so each has its own ego pose
    offsets = [kf.lidar.timestamp - c.timestamp for c in kf.cameras.values()]
    assert all(0 <= o < 60_000 for o in offsets) and len(set(offsets)) == 6
    assert all(c.ego_pose.token != kf.lidar.ego_pose.token for c in kf.cameras.values())
    assert len(kf.annotations) > 5
    assert (kf.annotations.size > 0).all()


def test_chunked_json_parsing_handles_braces_and_escapes(tmp_path):
    records = [{"token": f"{i:032x}", "description": 'a {tricky} "quoted" \\ value } {'} for i in range(500)]
    import json

    path = tmp_path / "t.json"
    path.write_text(json.dumps(records, indent=1))
    got = [r for chunk in iter_record_chunks(path, block_bytes=1000) for r in chunk]
    assert got == records


def test_sample_order_is_by_scene_then_time(tiny_synth):
    reader = open_dataset(tiny_synth, "v1.0-synth")
    s = reader.tables["sample"]
    ts = [int(s["timestamp"][s.row(t)]) for t in reader.sample_tokens]
    assert ts == sorted(ts)


@pytest.mark.parametrize("n", [1, 2])
def test_load_sweeps_single_keyframe(tiny_synth, n):
    reader = open_dataset(tiny_synth, "v1.0-synth")
    kf = reader.keyframe(reader.sample_tokens[-1])
    sweeps = reader.load_sweeps(kf, n)
    assert sweeps.num_sweeps == min(n, 2)
    assert sweeps.points.shape[0] == sweeps.time_lag.shape[0]
    assert (sweeps.time_lag >= 0).all()
