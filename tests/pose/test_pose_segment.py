"""Segmentation: back-projection, the support plane, cluster choice and the box checks."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy.spatial import cKDTree

from pointglip_data.errors import PointglipWarning, PoseInputError
from pointglip_data.geometry.transforms import apply_transform, invert_transform
from pointglip_data.pose.config import SegmentSettings
from pointglip_data.pose.records import RGBDFrame
from pointglip_data.pose.scenes import SceneSettings, SensorNoise, make_scene, render
from pointglip_data.pose.segment import backproject_box, box_to_pixels, choose_cluster, fit_plane_ransac, segment_object
from pointglip_data.pose.template import sample_mesh


@pytest.fixture(scope="module")
def clean_frame():
    """A noise-free rendered frame of the box object without an occluder, and a dense sample of its surface."""
    rng = np.random.default_rng(21)
    settings = SceneSettings(occlusion_probability=0.0, noise=SensorNoise.none())
    rendered = render(make_scene("box", rng, settings), rng, settings.noise)
    mesh = rendered.mesh
    surface, _, _ = sample_mesh(mesh.vertices, mesh.triangles, mesh.face_colors, 60000, rng)
    return rendered, cKDTree(surface)


def test_backprojection_lands_on_the_object_surface(clean_frame):
    rendered, surface = clean_frame
    frame = RGBDFrame.checked(rendered.color, rendered.depth_m, rendered.intrinsic)
    points, colors, uv = backproject_box(frame, (0, 0, frame.width, frame.height))
    on_target = rendered.target_mask[uv[:, 1], uv[:, 0]]
    points_obj = apply_transform(invert_transform(rendered.T_cam_from_object), points[on_target])
    dist, _ = surface.query(points_obj)
    assert on_target.sum() > 500
    assert np.percentile(dist, 99) < 0.0015
    assert colors.min() >= 0 and colors.max() <= 1


def test_segment_keeps_only_the_object_and_removes_the_table(clean_frame):
    rendered, surface = clean_frame
    frame = RGBDFrame.checked(rendered.color, rendered.depth_m, rendered.intrinsic)
    x1, y1, x2, y2 = rendered.box_xyxy
    box = np.array([x1 - 10, y1 - 10, x2 + 10, y2 + 10])
    segment = segment_object(frame, box, SegmentSettings(), np.random.default_rng(0))
    assert segment.stats["plane_removed"]
    dist, _ = surface.query(apply_transform(invert_transform(rendered.T_cam_from_object), segment.points_cam))
    assert segment.stats["points"] > 150
    assert np.mean(dist < 0.004) > 0.97  # voxel averaging rounds corners a little; no table points remain
    # Normals face the camera, curvature is the surface variation.
    assert np.all(np.einsum("nd,nd->n", segment.normals_cam, segment.points_cam) <= 1e-9)
    assert 0 <= segment.curvature.min() and segment.curvature.max() <= 1 / 3 + 1e-9


def test_ransac_plane_recovers_a_noisy_plane_among_outliers():
    rng = np.random.default_rng(6)
    normal = np.array([0.2, -0.9, -0.4])
    normal /= np.linalg.norm(normal)
    basis = np.linalg.svd(normal[None])[2][1:]
    on_plane = rng.uniform(-0.2, 0.2, (1500, 2)) @ basis + 0.8 * np.array([0, 0, 1.0]) + rng.normal(0, 0.001, (1500, 3))
    outliers = rng.uniform(-0.2, 0.2, (500, 3)) + [0, 0, 0.7]
    n, d, inliers = fit_plane_ransac(np.concatenate([on_plane, outliers]), 0.005, 64, rng)
    assert abs(abs(n @ normal) - 1) < 1e-3
    assert inliers[:1500].mean() > 0.95 and inliers[1500:].mean() < 0.1
    assert n @ (-on_plane.mean(axis=0)) > 0  # faces the camera at the origin


def test_cluster_choice_modes():
    # Cluster 0: big but at the box's edge (an occluder cut by the box); cluster 1: fills the box; 2: tiny, central.
    uv0 = np.column_stack([np.full(300, 2.0), np.linspace(0, 99, 300)])
    uv1 = np.column_stack([np.linspace(10, 95, 200), np.linspace(8, 92, 200)])
    uv2 = np.full((10, 2), 50.0)
    labels = np.concatenate([np.zeros(300), np.ones(200), np.full(10, 2), [-1]]).astype(np.int64)
    uv = np.concatenate([uv0, uv1, uv2, [[50.0, 50.0]]])
    box = (0, 0, 100, 100)
    assert choose_cluster(labels, uv, box, "largest") == 0
    assert choose_cluster(labels, uv, box, "iou") == 1
    assert choose_cluster(labels, uv, box, "centre") == 1
    assert choose_cluster(np.full(4, -1), uv[:4], box, "iou") == -1
    # Colour: a cluster whose colours match nothing of the object's loses, whatever its extent.
    uv_wide = uv.copy()
    uv_wide[:300, 0] = np.linspace(0, 60, 300)  # cluster 0 now spans 60 % of the box's width
    assert choose_cluster(labels, uv_wide, box, "iou") == 1
    assert choose_cluster(labels, uv_wide, box, "iou", np.where(labels == 1, 0.05, 1.0)) == 0


def test_box_checks():
    assert box_to_pixels([10.2, 5.0, 20.7, 9.5], 64, 48) == (10, 5, 21, 10)
    with pytest.warns(PointglipWarning, match="clipped"):
        assert box_to_pixels([-5, -5, 30, 30], 64, 48) == (0, 0, 30, 30)
    with pytest.raises(PoseInputError, match="outside"):
        box_to_pixels([70, 10, 90, 20], 64, 48)
    with pytest.raises(PoseInputError, match="no area"):
        box_to_pixels([10, 10, 10, 20], 64, 48)
    with pytest.raises(PoseInputError, match="4 finite numbers"):
        box_to_pixels([1, 2, 3], 64, 48)


def test_box_without_depth_is_reported(clean_frame):
    rendered, _ = clean_frame
    depth = rendered.depth_m.copy()
    depth[100:200, 100:200] = 0.0
    frame = RGBDFrame.checked(rendered.color, depth, rendered.intrinsic)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(PoseInputError, match="no valid depth"):
            segment_object(
                frame, np.array([110, 110, 190, 190]), SegmentSettings(), np.random.default_rng(0), "box.json"
            )
