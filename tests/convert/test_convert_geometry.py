"""Depth-map and box geometry: densification, splatting, 2D boxes (devkit reference, clip mode), culling floor."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pointglip_data.convert import ConvertConfig, class_map, convert_dataset
from pointglip_data.convert.densify import catmull_rom_weights, densify_rings, rings_from_elevation
from pointglip_data.convert.kernels import image_bounds
from pointglip_data.convert.keyframe import process_keyframe
from pointglip_data.convert.splat import splat_depth
from pointglip_data.geometry.boxes2d import box_iou, convex_bounds_in_image, project_box_outline
from pointglip_data.geometry.boxes3d import box_corners
from pointglip_data.nuscenes import open_dataset
from pointglip_data.synth import rig


def test_catmull_rom_weights_sum_to_one():
    w = catmull_rom_weights(5)
    np.testing.assert_allclose(w.sum(axis=1), 1.0)


def ring(points_xyz, ring_id=0):
    p = np.zeros((len(points_xyz), 5))
    p[:, :3] = points_xyz
    p[:, 3] = 10.0
    p[:, 4] = ring_id
    return p


def test_densify_inserts_k_points_on_smooth_ring_but_not_across_range_jumps():
    az = np.radians(np.arange(0, 20, 0.33))
    r = np.where(np.arange(len(az)) < 30, 10.0, 25.0)  # an object edge: 10 m then 25 m
    pts = ring(np.stack([r * np.cos(az), r * np.sin(az), np.zeros_like(az)], axis=1))
    dense = densify_rings(pts, np.zeros(len(pts), int), 5, max_gap=1.0)
    new = dense[len(pts) :]
    assert len(new) == 5 * (len(pts) - 2)  # every gap but the jump (and the open wrap-around) is filled
    rng_new = np.linalg.norm(new[:, :3], axis=1)
    assert np.all((np.abs(rng_new - 10) < 0.05) | (np.abs(rng_new - 25) < 0.05))  # nothing bridges 10 m -> 25 m


def test_densify_never_bridges_missing_returns():
    az = np.radians(np.concatenate([np.arange(0, 10, 0.33), np.arange(20, 30, 0.33)]))
    pts = ring(np.stack([10 * np.cos(az), 10 * np.sin(az), np.zeros_like(az)], axis=1))
    dense = densify_rings(pts, np.zeros(len(pts), int), 3, max_gap=1.0)
    new_az = np.degrees(np.arctan2(dense[len(pts) :, 1], dense[len(pts) :, 0]))
    assert not np.any((new_az > 10.1) & (new_az < 19.9))


def test_rings_from_elevation_recovers_beams():
    el = np.radians(np.linspace(-30.67, 10.67, 32))
    az = np.linspace(0, 2 * np.pi, 200, endpoint=False)
    E, A = np.meshgrid(el, az, indexing="ij")
    r = 15.0 + np.random.default_rng(0).normal(0, 0.02, E.shape)
    xyz = np.stack([r * np.cos(E) * np.cos(A), r * np.cos(E) * np.sin(A), r * np.sin(E)], axis=-1).reshape(-1, 3)
    rings = rings_from_elevation(xyz, 32)
    np.testing.assert_array_equal(rings, np.repeat(np.arange(32), 200))


def test_splat_weighted_mean_and_zbuffer():
    uv = np.array([[10.5, 10.5], [10.5, 10.5]])
    depth = np.array([10.0, 20.0])
    w = splat_depth(uv, depth, 20, 20, 1, 1, "weighted")
    assert w[10, 10] == pytest.approx(15.0) and (w > 0).sum() == 1
    z = splat_depth(uv, depth, 20, 20, 4, 4, "zbuffer")
    assert z[10, 10] == pytest.approx(10.0) and (z > 0).sum() == 16
    # a 4x4 window: the nearer of two points weighs more where it is nearer
    m = splat_depth(np.array([[10.2, 10.5], [11.8, 10.5]]), np.array([10.0, 20.0]), 30, 30, 4, 4, "weighted")
    assert m[10, 9] < m[10, 12]


def test_devkit_box_mode_reproduces_mmdetection3d_reference(real_fixture):
    ref = json.loads((real_fixture / "reference" / "mmdet3d_2d_boxes_ca9a282c.json").read_text())
    reader = open_dataset(real_fixture, "v1.0-mini")
    kf = reader.keyframe(ref["sample_token"])
    cfg = ConvertConfig(box_mode="devkit", classes="detection", min_visibility=0.0, min_points=0, interp_points=0)
    res = process_keyframe(kf, reader.load_lidar(kf.lidar), cfg, class_map("detection", reader.category_names))
    total = 0
    for cam, boxes in ref["cameras"].items():
        ours = np.array([b.xyxy for b in res.boxes2d if b.camera == cam]).reshape(-1, 4)
        theirs = np.array([b["bbox"] for b in boxes]).reshape(-1, 4)
        assert len(ours) == len(theirs), cam
        iou = box_iou(theirs, ours)
        assert (iou.max(axis=1) >= 0.99).all(), (cam, iou.max(axis=1).min())
        total += len(theirs)
    assert total == 84


def test_clip_mode_is_tight_where_devkit_shrinks_and_degenerate_hulls_never_crash():
    K = np.array(rig.CAMERA_SPECS[0].intrinsic)
    # a car beside the camera, its back half behind the image plane
    corners = box_corners([1.5, 0.5, 1.0], [1.9, 4.6, 1.7], [np.cos(np.pi / 4), 0, np.sin(np.pi / 4), 0])
    dk, okd = convex_bounds_in_image(*project_box_outline(corners, K, "devkit")[:2], 1600, 900)
    cl, okc = convex_bounds_in_image(*project_box_outline(corners, K, "clip")[:2], 1600, 900)
    assert okc[0]
    assert (cl[0, 2] - cl[0, 0]) * (cl[0, 3] - cl[0, 1]) >= (dk[0, 2] - dk[0, 0]) * (dk[0, 3] - dk[0, 1])
    # one or two valid points, or collinear ones: no exception, and zero area where the hull has none
    pts = np.array([[[100.0, 100.0]] * 8, [[50.0 + i, 60.0] for i in range(8)]])
    valid = np.array([[True] + [False] * 7, [True] * 8])
    boxes, ok = convex_bounds_in_image(pts, valid, 1600, 900)
    assert ok.all() and boxes[0, 2] == boxes[0, 0] and boxes[1, 3] == boxes[1, 1]


def test_compiled_image_bounds_equal_convex_bounds_in_image():
    """convert's compiled 2D bounds against the numpy reference, on sets inside, straddling, beyond the borders,
    with points on the borders and degenerate (coincident) sets."""
    rng = np.random.default_rng(1)
    seen = np.zeros(2, dtype=np.int64)
    for trial in range(200):
        m, k = int(rng.integers(1, 40)), int(rng.choice([8, 10, 16]))
        pts = rng.uniform(-800, 2400, (m, k, 2))
        if trial % 3 == 0:
            pts = np.round(pts / 100) * 100  # many points on the borders and on the same lines
        if trial % 7 == 0:
            pts[:, 1:] = pts[:, :1]
        valid = rng.random((m, k)) < 0.8
        w, h = np.full(m, 1600.0), rng.choice([900.0, 450.0], m)
        got, got_ok = image_bounds(pts, valid, w, h)
        want, want_ok = convex_bounds_in_image(pts, valid, w, h)
        np.testing.assert_array_equal(got_ok, want_ok)
        np.testing.assert_array_equal(got, want)
        seen += [want_ok.sum(), (~want_ok).sum()]
    assert (seen > 100).all()  # both hits and misses were compared


def test_occlusion_culling_against_synthetic_truth(tmp_path):
    from pointglip_data.synth import SynthConfig, generate

    root = tmp_path / "d"
    generate(
        SynthConfig(scenes=1, samples_per_scene=3, sweeps=False, camera_images=False, objects_per_scene=60, seed=3),
        root,
    )
    manifest = convert_dataset(
        root, "v1.0-synth", tmp_path / "o", ConvertConfig(scale=0.25, format="sparse"), splits=["all"]
    )
    score = manifest["culling"]["score"]
    assert score["boxes_in_view"] > 80
    assert score["precision"] >= 0.9 and score["recall"] >= 0.85, score


def test_multisweep_and_elevation_rings_add_points(tmp_path):
    from pointglip_data.synth import SynthConfig, generate

    root = tmp_path / "d"
    generate(SynthConfig(scenes=1, samples_per_scene=2, sweeps=True, camera_images=False, objects_per_scene=20), root)
    reader = open_dataset(root, "v1.0-synth")
    kf = reader.keyframe(reader.sample_tokens[-1])
    classes = class_map("raw", reader.category_names)
    one = process_keyframe(kf, reader.load_lidar(kf.lidar), ConvertConfig(scale=0.25), classes)
    sweeps = reader.load_sweeps(kf, 3, min_distance=0.0)
    pts = np.concatenate([sweeps.points, sweeps.sweep_index[:, None]], axis=1)
    three = process_keyframe(kf, pts, ConvertConfig(scale=0.25, sweeps=3, max_points=200_000), classes)
    assert sum(len(v.uv) for v in three.views) > 2 * sum(len(v.uv) for v in one.views)
    capped = process_keyframe(kf, pts, ConvertConfig(scale=0.25, sweeps=3, interp_points=0), classes)
    assert sum(len(v.uv) for v in capped.views) <= 50_000  # --max-points caps the aggregated sweeps
    elev = process_keyframe(kf, reader.load_lidar(kf.lidar), ConvertConfig(scale=0.25, rings="elevation"), classes)
    n_one, n_elev = sum(len(v.uv) for v in one.views), sum(len(v.uv) for v in elev.views)
    assert abs(n_elev - n_one) < 0.05 * n_one  # rings recovered from angles densify about as the ring column does


def test_visible_fractions_equal_a_plain_count_per_box():
    # The kernel counts without branches; it must give the shares a direct per-box count gives, edges included
    # (closed intervals), with boxes not `ok` or with NaN rows scoring 0.
    from pointglip_data.convert.kernels import visible_fractions

    rng = np.random.default_rng(5)
    for trial in range(200):
        n, m = int(rng.integers(0, 300)), int(rng.integers(0, 9))
        uv = np.round(rng.uniform(-5, 105, (n, 2)), 0)  # on the integer grid: many points on box edges
        depth = rng.uniform(0, 50, n)
        lo, hi = np.sort(np.round(rng.uniform(0, 100, (2, m, 2)), 0), axis=0)
        boxes = np.column_stack([lo, hi])  # x1, y1, x2, y2
        if m and trial % 4 == 0:
            boxes[0, 1] = np.nan
        near_z, ok = rng.uniform(0, 50, m), rng.random(m) < 0.8
        want = np.zeros(m)
        for j in range(m):
            inside = (
                (boxes[j, 0] <= uv[:, 0])
                & (uv[:, 0] <= boxes[j, 2])
                & (boxes[j, 1] <= uv[:, 1])
                & (uv[:, 1] <= boxes[j, 3])
            )
            if ok[j] and inside.any():
                want[j] = (inside & (depth >= near_z[j] - 0.5)).sum() / inside.sum()
        assert np.array_equal(visible_fractions(uv, depth, boxes, near_z, 0.5, ok), want)


def test_visible_fractions_skip_only_the_blocks_outside_a_box():
    # Points in image order (arcs along rings: a block of 32 consecutive ones has tight bounds), so most blocks
    # are skipped; boxes whose edges lie on points and on blocks' bounds, boxes over the whole image and
    # unbounded, and a count of points that leaves a part block: the shares of a direct per-box count.
    from pointglip_data.convert.kernels import visible_fractions

    rng = np.random.default_rng(8)
    for _ in range(60):
        arcs = []
        for _ in range(int(rng.integers(1, 40))):
            k = int(rng.integers(1, 90))
            u0, v0 = rng.uniform(-5, 105, 2)
            arcs.append(np.column_stack([u0 + np.arange(k) * rng.uniform(-1, 1), v0 + rng.normal(0, 0.5, k)]))
        uv = np.round(np.concatenate(arcs), 0)
        n = len(uv)
        depth = rng.uniform(0, 50, n)
        corners = uv[rng.integers(0, n, (12, 2))]  # box edges on points' coordinates
        boxes = np.column_stack([np.minimum(*corners.transpose(1, 0, 2)), np.maximum(*corners.transpose(1, 0, 2))])
        boxes = np.concatenate([boxes, [[-np.inf, -np.inf, np.inf, np.inf], [0, 0, 100, 100]]])
        m = len(boxes)
        near_z, ok = rng.uniform(0, 50, m), np.ones(m, bool)
        want = np.zeros(m)
        for j in range(m):
            x1, y1, x2, y2 = boxes[j]
            inside = (x1 <= uv[:, 0]) & (uv[:, 0] <= x2) & (y1 <= uv[:, 1]) & (uv[:, 1] <= y2)
            if inside.any():
                want[j] = (inside & (depth >= near_z[j] - 0.5)).sum() / inside.sum()
        assert np.array_equal(visible_fractions(uv, depth, boxes, near_z, 0.5, ok), want)
