"""The Argoverse 2 and KITTI imports on the real fixtures: what the tables hold equals the source, transformed."""

from __future__ import annotations

import numpy as np
import pyarrow.feather as feather
import pytest

from pointglip_data.geometry.transforms import (
    apply_transform,
    make_transform,
    matrix_to_quaternion,
    quaternion_multiply,
    quaternion_to_matrix,
)
from pointglip_data.importers import import_av2, import_kitti
from pointglip_data.importers.av2 import CATEGORY_MAP as AV2_MAP
from pointglip_data.importers.kitti import CATEGORY_MAP as KITTI_MAP
from pointglip_data.importers.kitti import VELODYNE_HEIGHT_M
from pointglip_data.nuscenes import open_dataset
from tests.importers.conftest import AV2_LOG, KITTI_FIXTURE


def _pose(df, row: int) -> np.ndarray:
    return make_transform(
        df.loc[row, ["qw", "qx", "qy", "qz"]].to_numpy(float), df.loc[row, ["tx_m", "ty_m", "tz_m"]].to_numpy(float)
    )


def test_av2_boxes_equal_the_source_cuboids_in_the_city_frame(av2_root):
    reader = open_dataset(av2_root, "v1.0-av2")
    ann = feather.read_table(AV2_LOG / "annotations.feather").to_pandas()
    poses = feather.read_table(AV2_LOG / "city_SE3_egovehicle.feather").to_pandas()
    sweeps = sorted(int(p.stem) for p in (AV2_LOG / "sensors" / "lidar").glob("*.feather"))
    assert len(reader.sample_tokens) == len(sweeps) == 2
    for token, ts in zip(reader.sample_tokens, sweeps):
        got = reader.annotations(token)
        src = ann[ann.timestamp_ns == ts].sort_values("track_uuid").reset_index(drop=True)
        assert len(got) == len(src) == 81
        T = _pose(poses, int(np.flatnonzero(poses.timestamp_ns.to_numpy() == ts)[0]))
        want_c = apply_transform(T, src[["tx_m", "ty_m", "tz_m"]].to_numpy(float))
        want_q = quaternion_multiply(
            np.broadcast_to(_quat_of(T), (len(src), 4)), src[["qw", "qx", "qy", "qz"]].to_numpy(float)
        )
        # match by centre (each cuboid's centre is unique), then compare everything to 1e-6 m
        d = np.linalg.norm(got.translation[:, None] - want_c[None], axis=2)
        match = d.argmin(axis=1)
        assert len(set(match.tolist())) == len(src)
        np.testing.assert_allclose(got.translation, want_c[match], atol=1e-6, rtol=0)
        np.testing.assert_allclose(got.size, src[["width_m", "length_m", "height_m"]].to_numpy(float)[match], atol=1e-6)
        R_got = quaternion_to_matrix(got.rotation)
        R_want = quaternion_to_matrix(want_q[match])
        np.testing.assert_allclose(R_got, R_want, atol=1e-9)
        assert list(got.category_names) == [AV2_MAP[c] for c in src.category.to_numpy()[match]]
        # our points-in-box counts (the devkit's test, in the written sweep) track the source's num_interior_pts
        src_pts = src.num_interior_pts.to_numpy()[match]
        assert np.corrcoef(got.num_lidar_pts, src_pts)[0, 1] > 0.99


def _quat_of(T: np.ndarray) -> np.ndarray:
    return matrix_to_quaternion(T[:3, :3])


def test_av2_instances_follow_track_ids_across_sweeps(av2_root):
    reader = open_dataset(av2_root, "v1.0-av2")
    a, b = (reader.annotations(t) for t in reader.sample_tokens)
    assert set(a.instance_tokens) == set(b.instance_tokens)
    ann = reader.tables["sample_annotation"]
    assert sum(ann.text("next", i) != "" for i in range(len(ann))) == 81  # each track linked sweep 1 -> sweep 2


def test_av2_sweep_is_the_source_points_in_the_up_lidar_frame(av2_root):
    reader = open_dataset(av2_root, "v1.0-av2")
    kf = reader.keyframe(reader.sample_tokens[0])
    pts = reader.load_lidar(kf.lidar)
    src = feather.read_table(sorted((AV2_LOG / "sensors" / "lidar").glob("*.feather"))[0]).to_pandas()
    xyz_ego = apply_transform(kf.lidar.calibration.T_ego_from_sensor, pts[:, :3].astype(np.float64))
    np.testing.assert_allclose(xyz_ego, src[["x", "y", "z"]].to_numpy(np.float64), atol=1e-4)
    np.testing.assert_array_equal(pts[:, 3], src.intensity.to_numpy(np.float32))
    np.testing.assert_array_equal(pts[:, 4], src.laser_number.to_numpy(np.float32))
    assert reader.cameras == tuple(kf.cameras) and len(kf.cameras) == 9


def _kitti_labels() -> list[list[str]]:
    lines = (KITTI_FIXTURE / "training" / "label_2" / "004139.txt").read_text().splitlines()
    return [ln.split() for ln in lines if ln.split() and ln.split()[0] != "DontCare"]


def _kitti_calib() -> dict[str, np.ndarray]:
    out = {}
    for line in (KITTI_FIXTURE / "training" / "calib" / "004139.txt").read_text().splitlines():
        k, _, v = line.partition(":")
        if v.strip():
            out[k] = np.array(v.split(), dtype=float)
    return out


def test_kitti_boxes_equal_the_labels_moved_to_the_ego_frame(kitti_root):
    reader = open_dataset(kitti_root, "v1.0-kitti")
    (token,) = reader.sample_tokens
    got = reader.annotations(token)
    labels = _kitti_labels()
    assert len(got) == len(labels) == 22
    calib = _kitti_calib()
    T = np.eye(4)
    T[:3, :] = calib["Tr_velo_to_cam"].reshape(3, 4)
    R0 = np.eye(4)
    R0[:3, :3] = calib["R0_rect"].reshape(3, 3)
    T_velo_from_rect = np.linalg.inv(R0 @ T)
    h, w, length = (np.array([float(r[i]) for r in labels]) for i in (8, 9, 10))
    xyz = np.array([[float(v) for v in r[11:14]] for r in labels])
    centre_rect = xyz.copy()
    centre_rect[:, 1] -= h / 2  # the label's point is the bottom centre; y points down
    want = apply_transform(T_velo_from_rect, centre_rect) + [0.0, 0.0, VELODYNE_HEIGHT_M]
    d = np.linalg.norm(got.translation[:, None] - want[None], axis=2)
    match = d.argmin(axis=1)
    assert sorted(match.tolist()) == list(range(22))
    np.testing.assert_allclose(got.translation, want[match], atol=1e-6, rtol=0)
    np.testing.assert_allclose(got.size, np.stack([w, length, h], axis=1)[match], atol=1e-6, rtol=0)
    assert list(got.category_names) == [KITTI_MAP[labels[j][0]] for j in match]
    # heading: the box's x axis is the label's heading (cos ry, 0, -sin ry) in the velodyne frame, flattened
    ry = np.array([float(r[14]) for r in labels])[match]
    heading = (T_velo_from_rect[:3, :3] @ np.stack([np.cos(ry), 0 * ry, -np.sin(ry)]))[:2].T
    heading /= np.linalg.norm(heading, axis=1, keepdims=True)
    x_axis = quaternion_to_matrix(got.rotation)[:, :2, 0]
    np.testing.assert_allclose(x_axis, heading, atol=1e-9)
    vis = {"4": 0, "3": 1, "1": 2}
    assert [vis[v] for v in got.visibility_tokens] == [int(labels[j][2]) for j in match]
    assert (got.num_lidar_pts > 0).sum() >= 20


def test_kitti_camera_projects_like_p2(kitti_root):
    """The CAM_IMAGE_2 calibration maps velodyne points to image_2 pixels as KITTI's P2 @ R0_rect @ Tr_velo_to_cam."""
    reader = open_dataset(kitti_root, "v1.0-kitti")
    kf = reader.keyframe(reader.sample_tokens[0])
    assert tuple(kf.cameras) == ("CAM_IMAGE_2",)
    pts = reader.load_lidar(kf.lidar)[:, :3].astype(np.float64)
    cam = kf.cameras["CAM_IMAGE_2"]
    p_cam = apply_transform(kf.T_cam_from_lidar("CAM_IMAGE_2"), pts)
    front = p_cam[:, 2] > 2
    uv = (cam.intrinsic @ p_cam[front].T).T
    uv = uv[:, :2] / uv[:, 2:]
    calib = _kitti_calib()
    T = np.eye(4)
    T[:3, :] = calib["Tr_velo_to_cam"].reshape(3, 4)
    R0 = np.eye(4)
    R0[:3, :3] = calib["R0_rect"].reshape(3, 3)
    # the written sweep is in the velodyne frame
    h = calib["P2"].reshape(3, 4) @ (R0 @ T @ np.c_[pts[front], np.ones(front.sum())].T)
    want = (h[:2] / h[2]).T
    assert np.percentile(np.abs(uv - want).max(axis=1), 99) < 0.05  # pixels (R0/Tr made rigid: sub-pixel)


@pytest.mark.parametrize("which", ["av2", "kitti"])
def test_imports_are_deterministic(which, request, tmp_path):
    fn = import_av2 if which == "av2" else import_kitti
    src = request.getfixturevalue(f"{which}_source")
    fn(src, tmp_path / "a")
    fn(src, tmp_path / "b")
    files = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*") if p.is_file())
    assert files
    for rel in files:
        assert (tmp_path / "a" / rel).read_bytes() == (tmp_path / "b" / rel).read_bytes(), rel


def test_kitti_rings_come_from_the_scan_order_and_the_elevation_estimate_is_documented(kitti_root):
    """The written ring column is the scan-order pass index (65 passes: the first starts mid-turn), each pass
    lower than the one before; convert's elevation estimator agrees with it on 13% of the points (docs/import.md)."""
    from pointglip_data.convert.densify import rings_from_elevation
    from pointglip_data.importers.kitti import rings_from_scan_order

    reader = open_dataset(kitti_root, "v1.0-kitti")
    pts = reader.load_lidar(reader.keyframe(reader.sample_tokens[0]).lidar)
    ring = pts[:, 4].astype(np.int64)
    assert ring.min() == 0 and ring.max() == 64 and (np.diff(ring) >= 0).all()
    el = np.arctan2(pts[:, 2], np.hypot(pts[:, 0], pts[:, 1]))
    medians = np.array([np.median(el[ring == r]) for r in range(65)])
    assert (np.diff(medians) < 0).all()
    estimate = rings_from_elevation(pts[:, :3], 64)
    beam = 64 - ring  # 0 = the lowest pass, as the estimator counts
    exact, within1 = np.mean(estimate == beam), np.mean(np.abs(estimate - beam) <= 1)
    assert 0.10 < exact < 0.16 and 0.30 < within1 < 0.38, (exact, within1)
    shuffled = pts[np.random.default_rng(0).permutation(len(pts)), :3]
    assert rings_from_scan_order(shuffled) is None  # no scan order: the importer falls back to the estimate
