"""The pose stage on a real sensor frame: PCL's organized stereo cloud of a mug (shared/fixtures/pcl-real).

No ground truth comes with it: the mug is cut from the scene with a box (a scan, as a user who scanned it would
have), handed over in a random object frame with noise, and its pose in the scene is then known (the frame's
inverse). Skips when the fixture is absent.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from pointglip_data.geometry.transforms import apply_transform, invert_transform
from pointglip_data.pose.benchmark import PCL_MUG_BOX, cut_scan, real_trials, run_real_rows
from pointglip_data.pose.config import PoseConfig
from pointglip_data.pose.pcd import read_pcd, write_pcd


def test_the_real_pcd_reads_like_open3d_reads_it(mug_pcd):
    o3d = pytest.importorskip("open3d")
    cloud = read_pcd(mug_pcd)
    assert (cloud.width, cloud.height) == (640, 480) and int(cloud.valid.sum()) == 209_280  # README's figures
    theirs = o3d.io.read_point_cloud(str(mug_pcd), remove_nan_points=False, remove_infinite_points=False)
    ok = cloud.valid
    np.testing.assert_array_equal(np.asarray(theirs.points)[ok], cloud.points[ok])
    np.testing.assert_allclose(np.asarray(theirs.colors)[ok] * 255, cloud.colors[ok], atol=1e-3)


def test_intrinsics_recovered_from_the_real_cloud(mug_frame):
    frame, fit = mug_frame
    K = frame.intrinsic
    assert fit.rms_px < 0.01 and fit.max_px < 0.1  # float32 coordinates of a pinhole stereo rig
    assert abs(K[0, 0] - K[1, 1]) < 0.01 and 900 < K[0, 0] < 1000  # square pixels
    assert frame.width == 640 and frame.height == 480 and np.count_nonzero(frame.depth_m) == fit.points


def test_segmentation_of_the_mug(mug_frame):
    frame, _ = mug_frame
    scan = cut_scan(frame, PCL_MUG_BOX, PoseConfig().segment)
    s = scan.stats
    assert s["plane_removed"] and s["clusters"] >= 1
    # The mug (about 10 cm wide with its handle, 12 cm tall) and not the table: compact, above the table plane.
    extent = scan.points_cam.max(axis=0) - scan.points_cam.min(axis=0)
    assert 800 < s["points"] < 3000 and 0.06 < extent.max() < 0.2, (s, extent)


def test_estimation_with_a_scan_template_in_random_frames(mug_frame):
    frame, _ = mug_frame
    scan = cut_scan(frame, PCL_MUG_BOX, PoseConfig().segment)
    trials = real_trials(scan, 3, seed=5)
    specs = [("pf", "pf", PoseConfig())]
    results = run_real_rows(specs, frame, PCL_MUG_BOX, trials, seed=5)["pf"]
    for r in results:
        assert r.errors is not None and r.errors.success, r
        assert r.errors.position_m < 0.003 and r.errors.rotation_rad < 0.05, r.errors


def test_template_and_estimate_from_pcd_files_end_to_end(cli, mug_frame, mug_pcd, tmp_path):
    """`pose template --cloud scan.pcd`, `pose estimate --cloud scene.pcd`, `pose score`: the CLI path a robotics
    user takes, with the true pose known through the random object frame."""
    frame, _ = mug_frame
    scan = cut_scan(frame, PCL_MUG_BOX, PoseConfig().segment)
    rng = np.random.default_rng(11)
    from pointglip_data.geometry.transforms import make_transform
    from pointglip_data.pose.rotations import random_rotations

    T_scan_from_cam = make_transform(random_rotations(1, rng)[0], np.array([0.3, -0.1, 0.2]))
    points = apply_transform(T_scan_from_cam, scan.points_cam) + rng.normal(0, 0.0005, scan.points_cam.shape)
    colors = np.rint(scan.colors * 255).astype(np.uint8)
    viewpoint = np.r_[T_scan_from_cam[:3, 3], 1.0, 0.0, 0.0, 0.0]
    write_pcd(tmp_path / "mug_scan.pcd", points, colors, encoding="binary", viewpoint=viewpoint)
    res = cli(
        "pose",
        "template",
        "--cloud",
        tmp_path / "mug_scan.pcd",
        "--name",
        "mug",
        "--out",
        tmp_path / "mug.npz",
        "--json",
    )
    assert res.code == 0, res.err
    summary = json.loads(res.out)
    T_true = invert_transform(T_scan_from_cam) @ np.asarray(summary["T_first_from_obj"])
    (tmp_path / "box.json").write_text(json.dumps(PCL_MUG_BOX.tolist()))
    (tmp_path / "truth.json").write_text(json.dumps({"T_cam_from_obj": T_true.tolist(), "symmetry": "none"}))
    out = tmp_path / "pose.json"
    res = cli(
        "pose", "estimate", "--cloud", mug_pcd, "--box", tmp_path / "box.json", "--template", tmp_path / "mug.npz",
        "--out", out, "--overlay", tmp_path / "mug.png",
    )  # fmt: skip
    assert res.code == 0, res.err
    assert "intrinsics from the cloud" in res.out
    record = json.loads(out.read_text())
    assert record["inputs"]["cloud"] == str(mug_pcd) and record["intrinsics"]["rms_px"] < 0.01
    score = cli("pose", "score", out, tmp_path / "truth.json", "--json")
    assert score.code == 0, score.err
    scores = json.loads(score.out)
    assert scores["success"] and scores["position_error_m"] < 0.003 and scores["rotation_error_rad"] < 0.05, scores
    assert (tmp_path / "mug.png").stat().st_size > 10_000
