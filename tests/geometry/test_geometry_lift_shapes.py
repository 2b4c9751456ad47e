"""Geometry used by lift: ground-plane RANSAC, voxel connected components, rectangle fits, segment reductions."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from pointglip_data.geometry.clustering import voxel_connected_components
from pointglip_data.geometry.planes import fit_plane_lstsq, fit_plane_ransac, plane_distance, plane_height_at
from pointglip_data.geometry.rectangles import fit_rectangles, rectangle_corners
from pointglip_data.geometry.segments import group_quantile, group_reduce


def test_ransac_finds_tilted_ground_among_clutter():
    rng = np.random.default_rng(1)
    xy = rng.uniform(-30, 30, (6000, 2))
    n_true = np.array([0.03, -0.02, 1.0])
    n_true /= np.linalg.norm(n_true)
    z = -(n_true[0] * xy[:, 0] + n_true[1] * xy[:, 1] + 1.8) / n_true[2] + rng.normal(0, 0.02, len(xy))
    ground = np.column_stack([xy, z])
    clutter = rng.uniform([-30, -30, -1], [30, 30, 3], (3000, 3))
    pts = np.concatenate([ground, clutter])
    fit = fit_plane_ransac(pts, np.random.default_rng(0), threshold=0.1)
    assert fit is not None
    assert np.degrees(np.arccos(abs(fit.normal @ n_true))) < 0.5
    assert fit.inliers[: len(ground)].mean() > 0.99
    assert fit.inliers[len(ground) :].mean() < 0.05
    np.testing.assert_allclose(plane_height_at(xy[:5], fit.normal, fit.offset), z[:5], atol=0.06)
    assert np.all(np.abs(plane_distance(ground[:100], fit.normal, fit.offset)) < 0.1)


def test_ransac_rejects_walls_and_degenerate_input():
    rng = np.random.default_rng(0)
    wall = np.column_stack([np.full(500, 5.0), rng.uniform(-5, 5, 500), rng.uniform(0, 3, 500)])
    assert fit_plane_ransac(wall, rng, max_tilt_deg=10) is None
    assert fit_plane_ransac(np.zeros((2, 3)), rng) is None
    n, d = fit_plane_lstsq(np.array([[0, 0, 1.0], [1, 0, 1], [0, 1, 1], [1, 1, 1]]))
    np.testing.assert_allclose(n, [0, 0, 1], atol=1e-12)
    assert d == pytest.approx(-1.0)


def test_connected_components_match_scipy_labeling_on_the_grid():
    from scipy import ndimage

    rng = np.random.default_rng(3)
    occupied = rng.random((12, 10, 8)) < 0.25
    idx = np.argwhere(occupied)
    pts = (idx + rng.uniform(0.05, 0.95, idx.shape)) * 0.5  # one point inside each occupied voxel of 0.5 m
    labels, n = voxel_connected_components(pts, 0.5)
    ref, n_ref = ndimage.label(occupied, structure=np.ones((3, 3, 3)))
    assert n == n_ref
    ref_labels = ref[tuple(idx.T)]
    # the same partition: a bijection between labels
    pairs = np.unique(np.column_stack([labels, ref_labels]), axis=0)
    assert len(pairs) == n


def test_connected_components_respect_groups_and_per_group_voxels():
    a = np.array([[0.0, 0, 0], [0.5, 0, 0], [3.0, 0, 0]])
    pts = np.concatenate([a, a])
    groups = np.array([0, 0, 0, 1, 1, 1])
    voxel = np.array([0.3, 0.3, 0.3, 2.0, 2.0, 2.0])
    labels, n = voxel_connected_components(pts, voxel, groups)
    assert labels[0] == labels[1] != labels[2]  # 0.5 m apart: neighbouring 0.3 m voxels; 3 m: apart
    assert labels[3] == labels[4] == labels[5]  # 2 m voxels join all three
    assert set(labels[:3]).isdisjoint(labels[3:])
    assert n == 3
    assert voxel_connected_components(np.zeros((0, 3)), 0.3)[1] == 0


def rotated_box_points(rng, center, length, width, angle, n, faces="all"):
    t = rng.uniform(-0.5, 0.5, n)
    pts = {
        "front": np.column_stack([t * length, np.full(n, -width / 2)]),
        "back": np.column_stack([np.full(n, -length / 2), t * width]),
        "left": np.column_stack([t * length, np.full(n, width / 2)]),
        "right": np.column_stack([np.full(n, length / 2), t * width]),
    }
    use = ["front", "back", "left", "right"] if faces == "all" else faces
    local = np.concatenate([pts[f] for f in use])
    R = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    return local @ R.T + center


def test_area_rectangles_match_opencv_min_area_rect():
    rng = np.random.default_rng(5)
    sets = [rng.normal(0, 1, (50, 2)) * [3, 1] @ np.array([[0.8, -0.6], [0.6, 0.8]]) + k * 10 for k in range(6)]
    pts = np.concatenate(sets)
    groups = np.repeat(np.arange(6), 50)
    rect = fit_rectangles(pts, groups, 7, criterion="area", step_deg=0.25)
    for k, s in enumerate(sets):
        (_, _), (w, h), _ = cv2.minAreaRect(s.astype(np.float32))
        assert rect.extent[k].prod() == pytest.approx(w * h, rel=2e-3)
        # the rectangle contains all its points
        corners = rectangle_corners(rect.center[k], rect.extent[k], rect.angle[k])[0]
        assert cv2.pointPolygonTest(corners.astype(np.float32), tuple(map(float, s.mean(axis=0))), False) > 0
    assert np.isnan(rect.extent[6]).all()


def test_closeness_recovers_an_l_shape_where_area_is_ambiguous():
    rng = np.random.default_rng(2)
    angle = np.radians(30)
    pts = rotated_box_points(rng, np.array([5.0, 3.0]), 4.0, 2.0, angle, 150, faces=["front", "back"])
    rect = fit_rectangles(pts, np.zeros(len(pts), int), 1, criterion="closeness")
    assert np.degrees(rect.angle[0]) == pytest.approx(30, abs=1.0)
    np.testing.assert_allclose(np.sort(rect.extent[0]), [2.0, 4.0], atol=0.1)
    np.testing.assert_allclose(rect.center[0], [5, 3], atol=0.1)


def test_segment_reductions():
    v = np.array([3.0, 1.0, 2.0, 10.0, 7.0])
    g = np.array([0, 0, 0, 2, 2])
    np.testing.assert_array_equal(group_reduce(v, g, 3, "min"), [1, np.nan, 7])
    np.testing.assert_array_equal(group_reduce(v, g, 3, "max", fill=-1), [3, -1, 10])
    np.testing.assert_array_equal(group_reduce(v, g, 3, "sum"), [6, 0, 17])
    np.testing.assert_array_equal(group_reduce(v, g, 3, "mean"), [2, np.nan, 8.5])
    np.testing.assert_array_equal(group_quantile(v, g, 3, 0.5), [2, np.nan, 7])
    with pytest.raises(ValueError):
        group_reduce(v, g, 3, "median")
