"""The per-detection geometry of lift on hand-made points: box fit with priors, push-back, cluster choice."""

from __future__ import annotations

import numpy as np
import pytest

from pointglip_data.geometry.planes import PlaneFit
from pointglip_data.lift.config import LiftConfig
from pointglip_data.lift.frustum import FrustumPairs, choose_clusters, fit_boxes

CAR = np.array([[1.9, 4.6, 1.7]])  # w, l, h


def ground() -> PlaneFit:
    return PlaneFit(np.array([0.0, 0.0, 1.0]), 0.0, np.zeros(0, bool), 0)


def face_points(rng, x0, x1, y0, y1, n=200, h=1.5):
    """Points on a vertical face from (x0, y0) to (x1, y1), z in (0.3, h)."""
    t = rng.uniform(0, 1, n)
    return np.column_stack([x0 + t * (x1 - x0), y0 + t * (y1 - y0), rng.uniform(0.3, h, n)])


def test_rear_face_only_is_pushed_back_to_the_prior_depth():
    rng = np.random.default_rng(0)
    # a car 20 m ahead, heading +x, centre (22.3, 0): the lidar at the origin sees only its rear face at x = 20
    pts = face_points(rng, 20.0, 20.0, -0.95, 0.95)
    center, size, yaw, ok = fit_boxes(
        pts, np.zeros(len(pts), int), 1, ground(), CAR, np.array([True]), np.zeros(2), LiftConfig()
    )
    assert ok[0]
    np.testing.assert_allclose(size[0], [1.9, 4.6, 1.7], atol=0.05)
    assert center[0, 0] == pytest.approx(22.3, abs=0.1)  # pushed back by half the prior's length
    assert center[0, 1] == pytest.approx(0.0, abs=0.1)
    assert np.cos(yaw[0]) == pytest.approx(1.0, abs=0.01)  # the rear face is the width: length along x
    assert center[0, 2] == pytest.approx(0.85, abs=0.05)  # on the ground plane


def test_l_shape_gives_the_heading_and_without_priors_the_extent():
    rng = np.random.default_rng(1)
    a = np.radians(25)
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    # rear face (width) and right side (length) of a car centred at (15, 5), heading 25 degrees
    local = np.concatenate(
        [face_points(rng, -2.3, -2.3, -0.95, 0.95)[:, :2], face_points(rng, -2.3, 2.3, -0.95, -0.95)[:, :2]]
    )
    xy = local @ R.T + [15.0, 5.0]
    pts = np.column_stack([xy, rng.uniform(0.3, 1.6, len(xy))])
    g = np.zeros(len(pts), int)
    center, size, yaw, _ = fit_boxes(pts, g, 1, ground(), CAR, np.array([True]), np.zeros(2), LiftConfig())
    assert np.degrees(yaw[0]) == pytest.approx(25, abs=1.5)
    np.testing.assert_allclose(center[0, :2], [15, 5], atol=0.15)
    _, size_np, _, _ = fit_boxes(pts, g, 1, ground(), CAR, np.array([True]), np.zeros(2), LiftConfig(size_priors=False))
    np.testing.assert_allclose(size_np[0, :2], [1.9, 4.6], atol=0.1)  # the L spans the whole footprint
    assert size_np[0, 2] == pytest.approx(1.6, abs=0.05)


def test_cluster_choice_prefers_the_nearest_of_tied_clusters():
    # one box, two clusters projecting over the whole box: a car at 10 m and a wall at 30 m; and a stray point
    g = 8
    u, v = np.meshgrid(np.linspace(0.5, 99.5, g), np.linspace(0.5, 49.5, g))
    uv = np.column_stack([u.ravel(), v.ravel()])
    n = len(uv)
    points = np.concatenate(
        [
            np.column_stack([np.full(n, 10.0), np.linspace(-1, 1, n), np.linspace(0.3, 1.5, n)]),  # car
            np.column_stack([np.full(n, 30.0), np.linspace(-3, 3, n), np.linspace(0.3, 3.0, n)]),  # wall
            [[20.0, 0.0, 1.0]],
        ]
    )
    pairs = FrustumPairs(
        det=np.zeros(2 * n + 1, int),
        row=np.arange(2 * n + 1),
        uv=np.concatenate([uv, uv, [[50.0, 25.0]]]),
        depth=points[:, 0],
    )
    selected, coverage, count = choose_clusters(pairs, points, np.array([[0.0, 0.0, 100.0, 50.0]]), 1, LiftConfig())
    assert selected[:n].all() and not selected[n:].any()
    assert coverage[0] == pytest.approx(1.0) and count[0] == n
