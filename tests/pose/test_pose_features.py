"""Array helpers of the pose stage: rotations, voxel filter, normals and curvature, farthest point sampling, HSV."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pointglip_data.pose.features import farthest_point_sampling, normals_and_curvature, rgb_to_hsv, voxel_filter
from pointglip_data.pose.rotations import (
    axis_angle_between,
    mean_rotation,
    perturb_rotations,
    random_rotations,
    rotation_angle,
    rotvec_to_matrix,
)


def test_rotvec_to_matrix_matches_scipy_including_zero():
    v = np.random.default_rng(0).normal(0, 1.5, (200, 3))
    v[0] = 0.0
    v[1] = 1e-9
    np.testing.assert_allclose(rotvec_to_matrix(v), Rotation.from_rotvec(v).as_matrix(), atol=1e-12)


def test_random_rotations_are_uniform_on_so3():
    R = random_rotations(20000, np.random.default_rng(1))
    np.testing.assert_allclose(R @ np.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), R.shape), atol=1e-9)
    assert np.allclose(np.linalg.det(R), 1.0)
    # The angle of a uniform rotation has density (1 - cos t) / pi on [0, pi]: mean pi/2 + 2/pi.
    angles = rotation_angle(np.eye(3)[None], R)
    assert abs(angles.mean() - (np.pi / 2 + 2 / np.pi)) < 0.02
    # Any fixed axis is mapped to a uniform direction: its mean is near the origin.
    assert np.linalg.norm(R[:, :, 2].mean(axis=0)) < 0.03


def test_mean_rotation_of_noisy_copies_is_the_centre():
    rng = np.random.default_rng(2)
    centre = random_rotations(1, rng)[0]
    noisy = perturb_rotations(np.repeat(centre[None], 500, 0), 0.2, rng)
    assert rotation_angle(mean_rotation(noisy), centre) < 0.03
    # Weights pick the heavy member.
    w = np.zeros(500)
    w[7] = 1.0
    assert rotation_angle(mean_rotation(noisy, w), noisy[7]) < 1e-6


def test_axis_angle_between_flip_symmetry():
    z = np.array([0.0, 0.0, 1.0])
    assert axis_angle_between(z, -z, flip_symmetric=True) == pytest.approx(0.0)
    assert axis_angle_between(z, -z, flip_symmetric=False) == pytest.approx(np.pi)


def test_voxel_filter_averages_per_voxel_in_input_order():
    points = np.array([[0.011, 0.0, 0.0], [0.001, 0.0, 0.0], [0.019, 0.0, 0.0], [0.003, 0.0, 0.0]])
    colors = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [0, 1.0, 0]])
    out, out_colors = voxel_filter(points, 0.01, colors)
    np.testing.assert_allclose(out, [[0.015, 0, 0], [0.002, 0, 0]])  # the voxel met first comes first
    np.testing.assert_allclose(out_colors, [[0.5, 0, 0.5], [0, 1.0, 0]])


def test_plane_has_zero_curvature_and_normals_face_the_viewpoint():
    rng = np.random.default_rng(3)
    xy = rng.uniform(-0.05, 0.05, (800, 2))
    points = np.column_stack([xy, np.full(800, 0.5)])
    normals, curvature = normals_and_curvature(points, 0.012, viewpoint=np.zeros(3))
    assert curvature.max() < 1e-9
    np.testing.assert_allclose(normals, np.broadcast_to([0.0, 0.0, -1.0], normals.shape), atol=1e-9)


def test_sphere_curvature_grows_as_radius_shrinks_and_normals_are_radial():
    rng = np.random.default_rng(4)

    def sphere(radius: float, n: int) -> np.ndarray:
        d = rng.normal(size=(n, 3))
        return radius * d / np.linalg.norm(d, axis=1, keepdims=True)

    # Same point density on both; surface variation of a cap grows like (neighbourhood / radius)^2.
    small = sphere(0.03, 1500)
    small_n, small_c = normals_and_curvature(small, 0.012, viewpoint=None)
    _, large_c = normals_and_curvature(sphere(0.10, int(1500 * (0.10 / 0.03) ** 2)), 0.012, viewpoint=None)
    assert np.median(small_c) > 4 * np.median(large_c) > 0
    assert np.median(np.abs(np.sum(small_n * small / 0.03, axis=1))) > 0.99


def test_farthest_point_sampling_spreads_points():
    rng = np.random.default_rng(5)
    points = rng.uniform(0, 1, (2000, 3))
    idx = farthest_point_sampling(points, 64, rng)
    assert len(set(idx.tolist())) == 64

    def min_gap(sel):
        d = np.linalg.norm(points[sel][:, None] - points[sel][None], axis=-1)
        return d[~np.eye(len(sel), dtype=bool)].min()

    assert min_gap(idx) > 2 * min_gap(rng.choice(2000, 64, replace=False))
    with pytest.raises(ValueError):
        farthest_point_sampling(points[:10], 11)


def test_rgb_to_hsv_hues():
    hsv = rgb_to_hsv(np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [0.5, 0.5, 0.5]]))
    np.testing.assert_allclose(hsv[:3, 0], [0.0, 1 / 3, 2 / 3], atol=1e-6)
    np.testing.assert_allclose(hsv[:3, 1:], 1.0, atol=1e-6)
    assert hsv[3, 1] == 0.0 and hsv[3, 2] == pytest.approx(0.5)
