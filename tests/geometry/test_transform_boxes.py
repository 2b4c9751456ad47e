"""geometry.boxes3d.transform_boxes: moving boxes into another frame moves their corners with the frame."""

from __future__ import annotations

import numpy as np

from pointglip_data.geometry.boxes3d import box_corners, transform_boxes
from pointglip_data.geometry.transforms import (
    apply_transform,
    make_transform,
    normalize_quaternions,
    quaternion_to_matrix,
)


def _random_rigid(rng: np.random.Generator) -> np.ndarray:
    q = normalize_quaternions(rng.normal(size=(1, 4)))[0]
    return make_transform(quaternion_to_matrix(q[None])[0], rng.normal(scale=20.0, size=3))


def test_corners_follow_the_frame():
    rng = np.random.default_rng(4)
    T = _random_rigid(rng)
    center = rng.normal(scale=30.0, size=(7, 3))
    size = rng.uniform(0.5, 5.0, size=(7, 3))
    rotation = normalize_quaternions(rng.normal(size=(7, 4)))
    center_dst, rotation_dst = transform_boxes(T, center, rotation)
    expected = apply_transform(T, box_corners(center, size, rotation).reshape(-1, 3)).reshape(7, 8, 3)
    np.testing.assert_allclose(box_corners(center_dst, size, rotation_dst), expected, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(rotation_dst, axis=1), 1.0, atol=1e-12)


def test_identity_and_empty():
    rng = np.random.default_rng(5)
    center = rng.normal(size=(3, 3))
    rotation = normalize_quaternions(rng.normal(size=(3, 4)))
    c, r = transform_boxes(np.eye(4), center, rotation)
    np.testing.assert_allclose(c, center)
    np.testing.assert_allclose(np.abs(np.sum(r * rotation, axis=1)), 1.0, atol=1e-12)  # q and -q are one rotation
    c, r = transform_boxes(_random_rigid(rng), np.zeros((0, 3)), np.zeros((0, 4)))
    assert c.shape == (0, 3) and r.shape == (0, 4)
