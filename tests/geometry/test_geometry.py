"""Geometry: quaternions against pyquaternion, rigid transforms, devkit-exact points-in-box, near-plane clipping."""

from __future__ import annotations

import numpy as np
from pyquaternion import Quaternion

from pointglip_data.geometry import (
    apply_transform,
    box_corners,
    invert_transform,
    make_transform,
    matrix_to_quaternion,
    points_in_boxes,
    project_points,
    quaternion_multiply,
    quaternion_to_matrix,
    yaw_to_quaternion,
)
from pointglip_data.geometry.clipping import clip_box_edges_near, clip_polygon_near


def random_quaternions(rng, n):
    q = rng.standard_normal((n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def test_quaternion_to_matrix_matches_pyquaternion():
    rng = np.random.default_rng(0)
    for q in random_quaternions(rng, 50):
        np.testing.assert_allclose(quaternion_to_matrix(q), Quaternion(q).rotation_matrix, atol=1e-13)


def test_matrix_to_quaternion_round_trip():
    rng = np.random.default_rng(1)
    q = random_quaternions(rng, 200)
    q[q[:, 0] < 0] *= -1
    back = matrix_to_quaternion(quaternion_to_matrix(q))
    np.testing.assert_allclose(back, q, atol=1e-12)


def test_quaternion_multiply_composes_rotations():
    rng = np.random.default_rng(2)
    a, b = random_quaternions(rng, 2)
    np.testing.assert_allclose(
        quaternion_to_matrix(quaternion_multiply(a, b)), quaternion_to_matrix(a) @ quaternion_to_matrix(b), atol=1e-13
    )


def test_invert_transform():
    rng = np.random.default_rng(3)
    T = make_transform(random_quaternions(rng, 1)[0], rng.normal(size=3) * 10)
    np.testing.assert_allclose(invert_transform(T) @ T, np.eye(4), atol=1e-12)
    p = rng.normal(size=(5, 3))
    np.testing.assert_allclose(apply_transform(invert_transform(T), apply_transform(T, p)), p, atol=1e-12)


def test_box_corners_devkit_order():
    corners = box_corners([0, 0, 0], [2.0, 4.0, 1.0], yaw_to_quaternion(0.0))[0]
    # devkit: first four corners face forward (+x = length/2), corner 0 is front-left-top
    np.testing.assert_allclose(corners[0], [2.0, 1.0, 0.5])
    assert (corners[:4, 0] == 2.0).all() and (corners[4:, 0] == -2.0).all()


def test_points_in_boxes_matches_box_frame_test():
    rng = np.random.default_rng(4)
    centers = rng.uniform(-10, 10, (20, 3))
    sizes = rng.uniform(0.5, 4, (20, 3))
    quats = random_quaternions(rng, 20)
    points = rng.uniform(-14, 14, (20000, 3))
    mask = points_in_boxes(points, centers, sizes, quats)
    R = quaternion_to_matrix(quats)
    local = np.einsum("mji,mnj->mni", R, points[None] - centers[:, None])  # R^T (p - c)
    half_lwh = 0.5 * sizes[:, [1, 0, 2]]
    expected = np.all(np.abs(local) <= half_lwh[:, None], axis=2)
    assert mask.sum() > 100
    np.testing.assert_array_equal(mask, expected)


def test_project_points():
    K = np.array([[1000.0, 0, 800], [0, 1000, 450], [0, 0, 1]])
    uv, depth = project_points(np.array([[1.0, -0.5, 10.0]]), K)
    np.testing.assert_allclose(uv, [[900.0, 400.0]])
    np.testing.assert_allclose(depth, [10.0])


def test_clip_box_edges_near_bounds_straddling_box():
    # a box from z = -2 to z = 4 straddles the near plane; its clipped outline stays at z >= near
    corners = box_corners(
        [0, 0, 1.0], [2.0, 2.0, 6.0], quaternion_multiply([np.cos(np.pi / 4), np.sin(np.pi / 4), 0, 0], [1, 0, 0, 0])
    )
    pts, valid = clip_box_edges_near(corners, 0.5)
    assert valid.any() and not valid[0, :8].all()
    assert (pts[valid][:, 2] >= 0.5 - 1e-12).all()


def test_clip_polygon_near():
    square = np.array([[-1, -1, -1.0], [1, -1, -1.0], [1, 1, 3.0], [-1, 1, 3.0]])
    clipped = clip_polygon_near(square, 1.0)
    assert len(clipped) == 4 and (clipped[:, 2] >= 1.0 - 1e-12).all()
    assert len(clip_polygon_near(square - [0, 0, 10], 1.0)) == 0
